"""Root (pelvis) and foot displacement: the paper's support-leg method and its successors.

- :mod:`._zupt`: zero-velocity-aided foot INS (per foot).
"""

from ._zupt import ZuptConfig as ZuptConfig
from ._zupt import ZuptOutput as ZuptOutput
from ._zupt import ZuptState as ZuptState
from ._zupt import zupt_init as zupt_init
from ._zupt import zupt_run as zupt_run
from ._zupt import zupt_step as zupt_step

__all__ = [n for n in dir() if not n.startswith("_")]
