from sb3_bcql.bcql.bcql import BCQL
from sb3_bcql.bcql.boundary import BoundaryTermMixin
from sb3_bcql.bcql.generators import BaseBoundaryGenerator, BoundaryStateGenerator, GaussianNoiseGenerator
from sb3_bcql.bcql.plotting import boundary_entropies, boundary_states, plot_boundary_states

__all__ = [
    "BCQL",
    "BaseBoundaryGenerator",
    "BoundaryTermMixin",
    "BoundaryStateGenerator",
    "GaussianNoiseGenerator",
    "boundary_entropies",
    "boundary_states",
    "plot_boundary_states",
]
