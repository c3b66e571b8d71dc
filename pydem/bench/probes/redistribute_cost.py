"""What a redistribution and a rebalance cost against a step, on subdomains of one GPU.

    PYTHONPATH=. python pydem/bench/probes/redistribute_cost.py [--n 160] [--domains 2] [--steps 50]
                                                              [--out DIR]

sc-dense frictional float32, n^3 particles (160: 4.1M) on `--domains` CUDA subdomains in one process
(one GPU): the step time over `--steps` steps, then a redistribution forced with the table as it is
(migration of the few that moved, ghosts, rows rebuilt, re-sort, list), then a re-cut: the owner table
rebalanced for a load skewed along the Hilbert curve, so about half the particles change rank, and the
redistribution that moves them. Each timed with the device synchronised around it; printed and written
to DIR/redistribute_cost.json in seconds and in step-times.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from pydem.bench.scenes import sc_dense
from pydem.decomposition import MultiDomainSimulation


def _timed(md, fn) -> float:
    for d in md.doms:
        d.backend.synchronize()
    t = time.perf_counter()
    fn()
    for d in md.doms:
        d.backend.synchronize()
    return time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=160)
    ap.add_argument("--domains", type=int, default=2)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    md = MultiDomainSimulation(sc_dense(args.n), args.domains, backend="cuda", rebalance_threshold=1e9)
    md.run(args.steps)                                      # (compiles, first lists)
    step = _timed(md, lambda: md.run(args.steps)) / args.steps
    redistribute = _timed(md, md.redistribute)
    part = md.partitioner
    counts = np.ones(part.owner.size)
    counts[part.order[: len(counts) // 2]] = 3.0             # (the first half of the curve weighs 3x)
    part.rebalance(counts)
    moved = md.n_migrated
    rebalance = _timed(md, md.redistribute)
    out = dict(n=md.n, domains=args.domains, step_s=step, redistribute_s=redistribute, rebalance_s=rebalance,
               redistribute_steps=redistribute / step, rebalance_steps=rebalance / step,
               migrated_by_rebalance=md.n_migrated - moved)
    print(json.dumps(out))
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "redistribute_cost.json").write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
