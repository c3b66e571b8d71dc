"""The work-precision sweep's table, orders of convergence, CSV and plot (error against run time)."""
from __future__ import annotations

import csv
import math

import numpy as np


def row_line(r):
    extra = " ".join(f"{k[4:]}={v:.2e}" for k, v in r.items() if k.startswith("err_"))
    return (f"{r['case']:12s} {r['backend']:5s} {r['precision']:7s} {r['velocity_estimate']:13s} "
            f"tc/{r['dt_div']:<4d} wall={r['wall_time']:8.3f}s error={r['error']:.3e}  {extra} {r['note'][:60]}")


def format_table(rows) -> str:
    return "\n".join(["case         backend precision estimate      dt       wall time  error (headline)  details"]
                     + [row_line(r) for r in rows])


def convergence_orders(rows) -> list[dict]:
    """Least-squares slope of log(error) against log(dt) per (case, backend, precision, estimate, metric)."""
    out = []
    keys = sorted({(r["case"], r["backend"], r["precision"], r["velocity_estimate"]) for r in rows})
    for key in keys:
        sel = [r for r in rows if (r["case"], r["backend"], r["precision"], r["velocity_estimate"]) == key]
        metrics = sorted({k for r in sel for k in r if k.startswith("err_") and not k.endswith("_max")})
        for metric in ["error"] + metrics:
            pts = [(1.0 / r["dt_div"], r[metric]) for r in sel if metric in r and np.isfinite(r[metric])
                   and r[metric] > (1e-11 if key[2] == "float64" else 1e-5)]
            if len(pts) < 2:
                continue
            x, y = np.log(np.array(pts)).T
            order = float(np.polyfit(x, y, 1)[0])
            out.append(dict(case=key[0], backend=key[1], precision=key[2], velocity_estimate=key[3],
                            metric=metric, order=order, points=len(pts)))
    return out


def format_orders(orders) -> str:
    lines = ["measured order of convergence (slope of log error vs log dt, float64):"]
    for o in orders:
        if o["precision"] == "float64":
            lines.append(f"  {o['case']:12s} {o['backend']:5s} {o['velocity_estimate']:13s} "
                         f"{o['metric']:22s} order = {o['order']:5.2f}  ({o['points']} steps)")
    return "\n".join(lines)


def write_csv(rows, path):
    cols = ["case", "backend", "precision", "velocity_estimate", "dt_div", "wall_time", "error"]
    extra = sorted({k for r in rows for k in r} - set(cols) - {"note"})
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols + extra + ["note"], restval="")
        w.writeheader()
        for r in rows:
            w.writerow(r)


def plot_work_precision(rows, path):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("work-precision: matplotlib is not installed; no plot written (pip install matplotlib)")
        return None
    cases = list(dict.fromkeys(r["case"] for r in rows))
    ncol = min(3, len(cases))
    nrow = math.ceil(len(cases) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 4.2 * nrow), squeeze=False)
    styles = {"float64": "-", "float32": ":", "mixed": "--"}
    marks = {"extrapolated": "o", "half_step": "s", "extrapolated2": "^"}
    for ax, case in zip(axes.flat, cases):
        sel = [r for r in rows if r["case"] == case]
        for variant in dict.fromkeys((r["backend"], r["precision"], r["velocity_estimate"]) for r in sel):
            pts = sorted((r["wall_time"], r["error"], r["dt_div"]) for r in sel
                         if (r["backend"], r["precision"], r["velocity_estimate"]) == variant
                         and np.isfinite(r["error"]) and r["error"] > 0)
            if not pts:
                continue
            t, e, _ = zip(*pts)
            ax.loglog(t, e, linestyle=styles.get(variant[1], "-"), marker=marks.get(variant[2], "x"),
                      label=" ".join(variant), ms=4)
        if case in ("wall", "binary"):
            ax.axhline(1e-3, color="grey", lw=0.8, ls="--")      # restitution's bound at t_c/50, every phase
            ax.text(ax.get_xlim()[0], 1.1e-3, " 0.1%", color="grey", fontsize=7, va="bottom")
        ax.set_title(case)
        ax.set_xlabel("wall time [s]")
        ax.set_ylabel("error (relative)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(cases):]:
        ax.axis("off")
    fig.suptitle("pydem work-precision: error against run time (points: dt = t_c/10 .. t_c/400)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
