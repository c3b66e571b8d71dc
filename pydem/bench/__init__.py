"""Benchmarks and checks, apart from the product: nothing outside this package imports it except
pydem/cli.py, which dispatches `pydem bench` to pydem.bench.cli.

    cli.py               `pydem bench`: its options and the sc-dense / pour timing on the NumPy backend
    scenes.py            the benchmark scenes (sc-dense, pour) and the timing rule
    gpu.py               the CUDA part of `pydem bench` (also `python -m pydem.bench.gpu`)
    domains.py           `pydem bench --domains K`: K subdomains of one process against one domain
    snapshot_overhead.py `pydem bench --snapshot-overhead`: a run taking snapshots against one taking none
    work_precision.py    `pydem bench --work-precision`: run time against error
    mpi_check.py         `mpiexec -n 2 python -m pydem.bench.mpi_check`: MPI ranks against one domain
    peers/               `pydem bench --peer-bundle`: DEM-Engine and LAMMPS on sc-dense (scripts shipped here)
    probes/              one-off probe scripts (GPU calls, A/B tables, peak memory on the CPU emulation, restitution phase)
"""
