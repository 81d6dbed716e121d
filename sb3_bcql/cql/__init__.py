from sb3_bcql.cql.cql import CQL
from sb3_bcql.cql.policies import CQLPolicy, MlpPolicy

__all__ = ["CQL", "CQLPolicy", "MlpPolicy"]
