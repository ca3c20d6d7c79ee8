"""settling: the Settling inference operator (proposal -> one-time tie-break -> gradient relaxation
on a consistency energy), its analytic reproduction and a learned test. See README.md."""

from settling.operator import OperatorConfig, SettleStats, settle

__version__ = "0.1.0"
__all__ = ["settle", "SettleStats", "OperatorConfig", "__version__"]
