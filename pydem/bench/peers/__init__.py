"""Peers on the same benchmark scene, in the same call on the same card (DESIGN.md section 6).

DEM-Engine comes as a carryable bundle (../shared/tools/deme-bundle.sh makes it; its run script and
scene script sit beside the bundle). It compiles its kernels for ~2 minutes at each start, so one size
a call. Its law is Hertz-Mindlin on the same lattice: the same contacts and work per step, not the same
trajectories.
"""
from __future__ import annotations

import json
import os
import subprocess
import tempfile
from pathlib import Path


def run_deme(bundle: str, n_side: int, steps: int = 2000, timeout: float = 540.0) -> dict:
    """Run DEM-Engine's sc-dense script from `bundle` (a .tar.xz with deme-run.sh beside it)."""
    bundle = Path(bundle).resolve()
    script = bundle.with_name("deme-run.sh")
    if not bundle.exists() or not script.exists():
        return dict(peer="DEM-Engine", error=f"bundle {bundle} or {script} missing")
    out = Path(tempfile.mkdtemp(prefix="deme-"))
    env = dict(os.environ, OUT=str(out))
    try:
        res = subprocess.run(["bash", str(script), str(bundle), str(n_side), str(steps)], capture_output=True,
                             text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return dict(peer="DEM-Engine", error=f"timed out after {timeout:.0f} s")
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    if res.returncode != 0 or not lines:
        return dict(peer="DEM-Engine", error=f"exit {res.returncode}: {res.stderr[-400:]}")
    return json.loads(lines[-1])
