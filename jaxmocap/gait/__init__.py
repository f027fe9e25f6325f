"""Stance/swing detection, gait phases, events and strides (see the method of record, §2 end).

Detectors take one foot's ``(..., T, 3)`` streams and return ``(..., T)`` stance masks; vmap or
batch over feet and trials.
"""

from ._adaptive import AdaptiveStanceConfig as AdaptiveStanceConfig
from ._adaptive import AdaptiveStanceFit as AdaptiveStanceFit
from ._adaptive import adaptive_stance as adaptive_stance
from ._adaptive import adaptive_stance_fit as adaptive_stance_fit
from ._adaptive import adaptive_stance_probability as adaptive_stance_probability
from ._adaptive import stride_period as stride_period
from ._contact import STANCE_METHODS as STANCE_METHODS
from ._contact import StanceConfig as StanceConfig
from ._cycles import CycleCurves as CycleCurves
from ._cycles import cycle_bounds as cycle_bounds
from ._cycles import normalise_cycles as normalise_cycles
from ._events import DOUBLE_SUPPORT as DOUBLE_SUPPORT
from ._events import LEFT_SWING as LEFT_SWING
from ._events import NO_SUPPORT as NO_SUPPORT
from ._events import PHASE_NAMES as PHASE_NAMES
from ._events import RIGHT_SWING as RIGHT_SWING
from ._events import GaitEvents as GaitEvents
from ._events import GaitSummary as GaitSummary
from ._events import Strides as Strides
from ._events import contact_events as contact_events
from ._events import detect_events as detect_events
from ._events import gait_phase as gait_phase
from ._events import strides as strides
from ._events import summarize as summarize
from ._outcomes import OUTCOME_DEFINITIONS as OUTCOME_DEFINITIONS
from ._outcomes import GaitOutcomes as GaitOutcomes
from ._outcomes import SideOutcomes as SideOutcomes
from ._outcomes import gait_outcomes as gait_outcomes
from ._outcomes import symmetry_index as symmetry_index
from ._stance import PaperStanceConfig as PaperStanceConfig
from ._stance import ShoeConfig as ShoeConfig
from ._stance import acc_norm as acc_norm
from ._stance import enforce_min_durations as enforce_min_durations
from ._stance import hamming_smooth as hamming_smooth
from ._stance import hysteresis as hysteresis
from ._stance import paper_stance as paper_stance
from ._stance import paper_statistic as paper_statistic
from ._stance import shoe_stance as shoe_stance
from ._stance import shoe_statistic as shoe_statistic
from ._stance import stance_probability as stance_probability
from ._stance import step_minima as step_minima

__all__ = [n for n in dir() if not n.startswith("_")]
