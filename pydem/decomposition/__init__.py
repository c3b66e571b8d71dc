"""Many subdomains: partitioners (Hilbert SFC, slice grid), halo and migration, transports, driver.

See docs/decomposition.md for the design; each module's docstring documents its own stage.
"""
from .partition import (HilbertPartitioner, Partitioner, SliceGridPartitioner, contiguous_split, imbalance,
                        make_partitioner)
from .transport import LocalTransport, MPITransport, Transport
from .driver import MultiDomainSimulation

__all__ = ["Partitioner", "HilbertPartitioner", "SliceGridPartitioner", "make_partitioner", "contiguous_split",
           "imbalance", "Transport", "LocalTransport", "MPITransport", "MultiDomainSimulation"]
