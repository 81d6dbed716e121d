from sb3_bcql.calql.calql import CalQL
from sb3_bcql.cql.policies import CQLPolicy, MlpPolicy

__all__ = ["CQLPolicy", "CalQL", "MlpPolicy"]
