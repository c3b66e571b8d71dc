"""`pydem bench --domains K ...`: the same sc-dense scene on K subdomains of one process (LocalTransport)
against the single-domain run, one backend, in the same call. On one GPU this is the cost of the
decomposition's machinery (halo refresh, skin test, ghost rows) that several ranks sharing a GPU pay;
on several GPUs of one host, subdomain k runs on GPU k mod the device count.
Timing rule as `pydem bench`: warm-up steps, then timed steps with redistributions included.
"""
from __future__ import annotations

import time


def _timed(sim, steps: int, warmup: int) -> float:
    sim.run(steps=warmup, chunk=max(warmup, 1))
    t0 = time.perf_counter()
    sim.run(steps=steps, chunk=steps)
    for b in [d.backend for d in sim.doms] if hasattr(sim, "doms") else [sim.backend]:
        if hasattr(b, "synchronize"):
            b.synchronize()                      # the GPU's last step is done
    return time.perf_counter() - t0


def domains_bench(scene, domains, backend: str, steps: int, warmup: int) -> list:
    """[{domains, particle_steps_per_s, ratio_to_single, redistributions, ghosts}] for each K in
    `domains` (0 = the single-domain Simulation, the reference of the ratios)."""
    from ..decomposition.driver import MultiDomainSimulation
    from ..simulation import Simulation
    n = len(scene.particles)
    out = []
    wall0 = _timed(Simulation(scene, backend=backend), steps, warmup)
    out.append(dict(domains=0, backend=backend, n=n, steps=steps, wall_s=wall0, particle_steps_per_s=n * steps / wall0,
                    ratio_to_single=1.0))
    for k in domains:
        md = MultiDomainSimulation(scene, k, backend=backend)
        wall = _timed(md, steps, warmup)
        st = md.stats()
        out.append(dict(domains=k, backend=backend, n=n, steps=steps, wall_s=wall, particle_steps_per_s=n * steps / wall,
                        ratio_to_single=wall0 / wall, redistributions=st["redistributions"],
                        ghosts=int(sum(st["ghosts"])), migrated=st["migrated"]))
    return out
