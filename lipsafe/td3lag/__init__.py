"""TD3-Lag: the Lagrangian safe-RL baseline (OmniSafe's semantics on stable-baselines3's TD3)."""

from lipsafe.td3lag.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, TD3LagPolicy
from lipsafe.td3lag.td3lag import TD3Lag

__all__ = ["CnnPolicy", "MlpPolicy", "MultiInputPolicy", "TD3Lag", "TD3LagPolicy"]
