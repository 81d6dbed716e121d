from sb3_bcql.discrete_bc.discrete_bc import DiscreteBC
from sb3_bcql.discrete_bc.policies import CategoricalPolicy, MlpPolicy

__all__ = ["CategoricalPolicy", "DiscreteBC", "MlpPolicy"]
