"""Root (pelvis) and foot displacement: the paper's support-leg method and its successors.

- :mod:`._root`: the paper's support-leg method (Eq. 12-15), a signed version, and 3-D forward
  kinematics anchored on the stance foot.
- :mod:`._zupt`: zero-velocity-aided foot INS (per foot; optional accelerometer-bias states and
  level-floor prior); :mod:`._smoother`: its offline RTS smoother; :mod:`._zupt_run`: either
  over a whole recording (``zupt_run``).
- :mod:`._fused`: both feet's INS fused with the leg chain (inter-foot vector and foot attitude
  as measurements) — method (d)+(c).
"""

from ._config import DISPLACEMENT_METHODS as DISPLACEMENT_METHODS
from ._config import DisplacementConfig as DisplacementConfig
from ._foot import FootStrides as FootStrides
from ._foot import foot_strides as foot_strides
from ._foot import stance_runs as stance_runs
from ._fused import FusedConfig as FusedConfig
from ._fused import FusedTrajectory as FusedTrajectory
from ._fused import chain_foot_sensors as chain_foot_sensors
from ._fused import fused_displacement as fused_displacement
from ._root import FkTrajectory as FkTrajectory
from ._root import apply_knee_zero as apply_knee_zero
from ._root import chain_support as chain_support
from ._root import fit_knee_zero as fit_knee_zero
from ._root import fk_displacement as fk_displacement
from ._root import paper_displacement as paper_displacement
from ._root import signed_displacement as signed_displacement
from ._root import support_side as support_side
from ._smoother import SamplingNoiseFit as SamplingNoiseFit
from ._smoother import calibrate_sampling_noise as calibrate_sampling_noise
from ._smoother import zupt_smooth as zupt_smooth
from ._trial_smoother import TrialSmootherConfig as TrialSmootherConfig
from ._trial_smoother import TrialSmootherSolution as TrialSmootherSolution
from ._trial_smoother import smooth_trajectories as smooth_trajectories
from ._trial_smoother import smooth_trial as smooth_trial
from ._zupt import ZuptConfig as ZuptConfig
from ._zupt import ZuptOutput as ZuptOutput
from ._zupt import ZuptState as ZuptState
from ._zupt import zupt_init as zupt_init
from ._zupt import zupt_step as zupt_step
from ._zupt_run import zupt_run as zupt_run

__all__ = [n for n in dir() if not n.startswith("_")]
