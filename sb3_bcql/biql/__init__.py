from sb3_bcql.biql.biql import BIQL
from sb3_bcql.biql.policies import BIQLPolicy, MlpPolicy

__all__ = ["BIQL", "BIQLPolicy", "MlpPolicy"]
