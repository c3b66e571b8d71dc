"""Ratios of an A/B call's benches (pydem/bench/probes/gpu_ab.sh ab.txt, pydem/bench/probes/gpu_peer_sizes.sh): each
variant's particle-steps/s against the mean of the default builds of the same scene in the same file.
    python pydem/bench/probes/ab_table.py RESULTS/ab.txt
"""
import re
import sys
from collections import defaultdict

rows, variant, parity = [], None, {}
for line in open(sys.argv[1]):
    m = re.match(r"== variant: (.*?)( --n .*)?$", line.strip())
    if m:
        variant = m.group(1).strip()
        continue
    m = re.match(r"\s*(\d+ (passed|failed).*)", line)
    if m and variant is not None:
        parity[variant] = m.group(1)
    m = re.match(r"cuda\s+(\S+)\s+N=(\d+)\s+(friction|frictionless)\s+\S+\s+([\d.e+]+) particle-steps/s", line)
    if m and variant is not None:
        rows.append((variant, m.group(1), int(m.group(2)), m.group(3), float(m.group(4))))
base = defaultdict(list)
for v, sc, n, fr, r in rows:
    if v == "default":
        base[(sc, n, fr)].append(r)
print("| variant | scene | N | particle-steps/s | / default (mean of %s) | parity |" % "the default runs")
print("| --- | --- | --- | --- | --- | --- |")
for v, sc, n, fr, r in rows:
    b = base.get((sc, n, fr))
    ratio = f"{r / (sum(b) / len(b)):.3f}" if b else "-"
    print(f"| {v} | {sc} {fr} | {n:,} | {r:.3e} | {ratio} | {parity.get(v, '')} |")
for k, b in base.items():
    if len(b) > 1:
        print(f"\ndefault runs of {k}: {', '.join(f'{x:.3e}' for x in b)} (spread {100 * (max(b) - min(b)) / min(b):.1f}%)")
