from sb3_bcql.discrete_cql.discrete_cql import DiscreteCQL
from sb3_bcql.discrete_cql.policies import DiscreteQPolicy, MlpPolicy, QRMlpPolicy, QuantileQPolicy

__all__ = ["DiscreteCQL", "DiscreteQPolicy", "MlpPolicy", "QRMlpPolicy", "QuantileQPolicy"]
