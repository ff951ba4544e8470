"""SafeLSDPG: the cost-aware LSDPG (docs/design.md §5b)."""

from lipsafe.safe_lsdpg.safe_lsdpg import SafeLSDPG
from lipsafe.safe_lsdpg.settings import MarginCertificate, ShieldSettings

__all__ = ["MarginCertificate", "SafeLSDPG", "ShieldSettings"]
