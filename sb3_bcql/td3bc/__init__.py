from sb3_bcql.td3bc.policies import MlpPolicy, TD3BCPolicy
from sb3_bcql.td3bc.td3bc import TD3BC

__all__ = ["MlpPolicy", "TD3BC", "TD3BCPolicy"]
