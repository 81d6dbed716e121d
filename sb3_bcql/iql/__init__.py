from sb3_bcql.iql.iql import IQL
from sb3_bcql.iql.policies import IQLPolicy, MlpPolicy

__all__ = ["IQL", "IQLPolicy", "MlpPolicy"]
