"""Run a small scene over MPI ranks and compare with the single-domain run (rank 0 reports).

    mpiexec -n 2 python -m pydem.bench.mpi_check [--steps 200] [--partitioner hilbert] [--backend cuda]
    mpiexec -n 3 python -m pydem.bench.mpi_check --scene-file pile.toml [--chunk 500]

Prints one JSON line on rank 0 (max relative position error, contact sets equal, max xi error,
migrations, ghosts per rank) and exits 1 when the runs differ or ownership breaks. The reference is
the single-domain NumPy run; with --backend cuda the ranks run CUDA subdomains (ranks of one node
share its GPUs round robin) and xi is held to the GPU parity tolerance (1e-5 relative) instead of 1e-12.
With --scene-file each rank makes only its share of the file's particles (chunks of --chunk particles,
generators.CHUNK by default); the report adds whether the shares join to the one-process scene and
each rank's rows before the first redistribution.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys

import numpy as np

from ..neighbors import min_image


def gas_scene(n=(5, 5, 5), speed=2.0, seed=3):
    """Frictional spheres with random velocities in a box periodic in x and y, walls in z, gravity."""
    from ..config import Domain, Material, Options, Particles, Scene, Wall
    d = 1e-3
    s = 1.1 * d
    rng = np.random.default_rng(seed)
    g = [(np.arange(c) + 0.5) * s for c in n]
    pos = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3) + rng.uniform(-0.04 * d, 0.04 * d, (int(np.prod(n)), 3))
    hi = (n[0] * s, n[1] * s, 2 * n[2] * s)
    mat = Material(density=2500.0, k=1000.0, gamma=0.0131, kt=2000.0 / 7, mu=0.5)
    return Scene(particles=Particles(position=pos, radius=np.full(len(pos), 0.5 * d), velocity=rng.normal(0, speed, pos.shape)),
                 materials=(mat,), walls=(Wall((0, 0, 0), (0, 0, 1)), Wall((0, 0, hi[2]), (0, 0, -1))),
                 domain=Domain((0, 0, 0), hi, (True, True, False)), gravity=(0, 0, -9.81), dt=1.6e-6,
                 options=Options(precision="float64"), name="gas")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--partitioner", default="hilbert")
    ap.add_argument("--backend", default="numpy", choices=("numpy", "cuda"))
    ap.add_argument("--scene-file", default=None)
    ap.add_argument("--chunk", type=int, default=None)
    args = ap.parse_args(argv)
    from mpi4py import MPI
    from ..decomposition.driver import MultiDomainSimulation
    from ..decomposition.transport import MPITransport
    from ..simulation import Simulation

    comm = MPI.COMM_WORLD
    extra = {}
    if args.scene_file:
        from .. import generators
        from ..scene_file import load_scene_file
        from ..share import ShareSpec
        if args.chunk:
            generators.CHUNK = args.chunk
        scene = load_scene_file(args.scene_file, ShareSpec(comm.Get_rank(), comm.Get_size(), comm.allgather))[0]
        shares = comm.gather({k: getattr(scene.particles, k) for k in ("id", "position", "radius", "velocity",
                                                                       "material")})
    else:
        scene = gas_scene()
    md = MultiDomainSimulation(scene, comm.Get_size(), partitioner=args.partitioner, transport=MPITransport(comm),
                               check_ownership=True, rebalance_threshold=1.05, backend=args.backend)
    rows_before = comm.allgather(md.rows_before_redistribution[0])
    owner_at_start, rebalances_at_start = md.partitioner.owner.copy(), md.n_rebalances
    md.run(args.steps)
    st, ct, stats = md.state(), md.contacts(), md.stats()
    if comm.Get_rank() != 0:
        return 0
    if args.scene_file:
        scene = load_scene_file(args.scene_file)[0]            # the whole scene, for the reference
        joined = {k: np.concatenate([s[k] for s in shares]) for k in shares[0]}
        from ..decomposition.partition import make_partitioner
        one = make_partitioner(args.partitioner, md.grid.ncell, comm.Get_size())   # (the table one process makes)
        one.rebalance(one.block_counts(md._cells(scene.particles.position)))
        extra = dict(rows_before=rows_before, n=len(scene.particles), rebalances_at_start=rebalances_at_start,
                     table_as_one_process=bool(np.array_equal(one.owner, owner_at_start)),
                     scene_identical=all(np.array_equal(v, getattr(scene.particles, k)) for k, v in joined.items()))
    ref = Simulation(scene, backend="numpy")
    ref.run(args.steps)
    a, c = ref.state(), ref.contacts()
    d = min_image(st["position"] - a["position"], md.model.hi - md.model.lo, md.model.periodic)
    err = float(np.max(np.abs(d)) / np.max(np.abs(a["position"])))
    same = bool(np.array_equal(c["i"], ct["i"]) and np.array_equal(c["j"], ct["j"])
                and np.array_equal(c["wall_particle"], ct["wall_particle"]))
    xi_err = float(np.max(np.abs(c["xi"] - ct["xi"]), initial=0.0)) if same else None
    xi_tol = 1e-12 if args.backend == "numpy" else 1e-5 * float(np.max(np.abs(c["xi"]), initial=1e-30))
    # (NumPy ranks sum the same pair terms in the same order as one process: every array is the same bits)
    identical = all(np.array_equal(a[k], st[k]) for k in ("id", "position", "velocity", "angular_velocity")) and \
        all(np.array_equal(c[k], ct[k]) for k in c)
    ok = same and err < 1e-9 and np.array_equal(a["id"], st["id"]) and (xi_err is not None and xi_err < xi_tol) \
        and extra.get("scene_identical", True)
    digest = hashlib.sha256(b"".join(np.ascontiguousarray(st[k]).tobytes()
                                     for k in ("id", "position", "velocity", "angular_velocity"))).hexdigest()
    print(json.dumps(dict(ranks=comm.Get_size(), steps=args.steps, backend=args.backend, rel_position_error=err, contacts_equal=same,
                          bit_identical=bool(identical), state_digest=digest, buffers=md.transport.describe_buffers(),
                          n_contacts=int(len(c["i"])), xi_error=xi_err, ok=bool(ok),
                          rolling_torques=int(np.count_nonzero(np.any(c["roll"] != 0, axis=1))) if "roll" in c else 0,
                          **stats, **extra)))
    sys.stdout.flush()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
