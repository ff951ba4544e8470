"""lipsafe: learning continuous control without ever executing a random action.

Importing lipsafe registers its environments with gymnasium (``gym.make("HazardPointMass-v0")``). The
public classes are imported when first used (``from lipsafe import LSDPG`` imports LSDPG and what it
needs, not DPO's solvers): a process that trains one learner carries only that learner's imports.
"""

from importlib import import_module
from typing import TYPE_CHECKING, Any

import lipsafe.envs  # noqa: F401 - registers the environments
from lipsafe.version import __version__

_WHERE = {
    "DPO": "lipsafe.dpo",
    "LSDPG": "lipsafe.lsdpg",
    "PGPE": "lipsafe.pgpe",
    "REINFORCE": "lipsafe.reinforce",
    "LipschitzMLP": "lipsafe.nn",
    "InitialPolicy": "lipsafe.lsdpg.settings",
    "LipschitzSettings": "lipsafe.lsdpg.settings",
    "MarginCertificate": "lipsafe.safe_lsdpg.settings",
    "MultiplierSettings": "lipsafe.common.lagrange",
    "certified_lipschitz": "lipsafe.nn",
    "NeighbourDictReplayBuffer": "lipsafe.common.buffers",
    "NeighbourReplayBuffer": "lipsafe.common.buffers",
    "NeighbourHerReplayBuffer": "lipsafe.common.her",
    "NeighbourSettings": "lipsafe.lsdpg.settings",
    "OptimisticExploration": "lipsafe.lsdpg.settings",
    "SafeLSDPG": "lipsafe.safe_lsdpg",
    "SafetyMetricsCallback": "lipsafe.safety",
    "ShieldSettings": "lipsafe.safe_lsdpg.settings",
    "TD3Lag": "lipsafe.td3lag",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(import_module(_WHERE[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'lipsafe' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_WHERE])


if TYPE_CHECKING:  # what type checkers and IDEs see
    from lipsafe.common.buffers import NeighbourDictReplayBuffer, NeighbourReplayBuffer
    from lipsafe.common.her import NeighbourHerReplayBuffer
    from lipsafe.common.lagrange import MultiplierSettings
    from lipsafe.dpo import DPO
    from lipsafe.lsdpg import LSDPG
    from lipsafe.lsdpg.settings import InitialPolicy, LipschitzSettings, NeighbourSettings, OptimisticExploration
    from lipsafe.nn import LipschitzMLP, certified_lipschitz
    from lipsafe.pgpe import PGPE
    from lipsafe.reinforce import REINFORCE
    from lipsafe.safe_lsdpg import SafeLSDPG
    from lipsafe.safe_lsdpg.settings import MarginCertificate, ShieldSettings
    from lipsafe.safety import SafetyMetricsCallback
    from lipsafe.td3lag import TD3Lag

__all__ = [
    "DPO",
    "LSDPG",
    "PGPE",
    "REINFORCE",
    "InitialPolicy",
    "LipschitzMLP",
    "LipschitzSettings",
    "MarginCertificate",
    "MultiplierSettings",
    "NeighbourDictReplayBuffer",
    "NeighbourHerReplayBuffer",
    "NeighbourReplayBuffer",
    "NeighbourSettings",
    "OptimisticExploration",
    "SafeLSDPG",
    "SafetyMetricsCallback",
    "ShieldSettings",
    "TD3Lag",
    "__version__",
    "certified_lipschitz",
]
