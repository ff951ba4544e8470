"""lipsafe: learning continuous control without ever executing a random action.

Importing lipsafe registers its environments with gymnasium (``gym.make("HazardPointMass-v0")``).
"""

import lipsafe.envs  # noqa: F401 - registers the environments
from lipsafe.common.buffers import NeighbourDictReplayBuffer, NeighbourReplayBuffer
from lipsafe.common.her import NeighbourHerReplayBuffer
from lipsafe.dpo import DPO
from lipsafe.lsdpg import LSDPG
from lipsafe.nn import LipschitzMLP, certified_lipschitz
from lipsafe.pgpe import PGPE
from lipsafe.reinforce import REINFORCE
from lipsafe.safe_lsdpg import SafeLSDPG
from lipsafe.safety import SafetyMetricsCallback
from lipsafe.td3lag import TD3Lag
from lipsafe.version import __version__

__all__ = [
    "DPO",
    "LSDPG",
    "PGPE",
    "REINFORCE",
    "LipschitzMLP",
    "NeighbourDictReplayBuffer",
    "NeighbourHerReplayBuffer",
    "NeighbourReplayBuffer",
    "SafeLSDPG",
    "SafetyMetricsCallback",
    "TD3Lag",
    "__version__",
    "certified_lipschitz",
]
