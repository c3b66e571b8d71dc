"""pydem: Discrete Element Method for granular materials on GPUs (CUDA) and CPUs (NumPy reference)."""
from .config import Domain, Material, Options, PairParams, Particles, Scene, Wall
from .errors import CapacityError, ConfigError, InstabilityError
from .simulation import Simulation

__version__ = "0.1.0"
__all__ = ["Domain", "Material", "Options", "PairParams", "Particles", "Scene", "Wall", "Simulation",
           "ConfigError", "InstabilityError", "CapacityError", "__version__"]
