from sb3_bcql.discrete_bcq.discrete_bcq import DiscreteBCQ
from sb3_bcql.discrete_bcq.policies import DiscreteBCQPolicy, MlpPolicy

__all__ = ["DiscreteBCQ", "DiscreteBCQPolicy", "MlpPolicy"]
