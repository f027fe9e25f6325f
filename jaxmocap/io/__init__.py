"""Trial files, OpenSim files and dataset readers.

- :func:`read_trial`, :func:`read_trial_with_report`, :func:`write_trial`: the
  ``jaxmocap-trial/1`` format (CSV or Parquet + JSON sidecar; see
  ``jaxmocap/docs/pages/trial-format.md``).
- :mod:`jaxmocap.io.opensim`: OpenSense ``.sto`` orientation tables and ``.mot`` joint angles.
- :mod:`jaxmocap.io.datasets`: readers for public datasets (imported on demand).
- :mod:`jaxmocap.io.serial`: serial recording (needs pyserial; never imported from here).
"""

from . import opensim as opensim
from ._trial_issues import TrialFormatError as TrialFormatError
from ._trial_issues import TrialIssue as TrialIssue
from ._trial_issues import TrialReport as TrialReport
from ._trial_issues import TrialWarning as TrialWarning
from ._trial_writer import trial_columns as trial_columns
from ._trial_writer import write_trial as write_trial
from ._trialfile import read_trial as read_trial
from ._trialfile import read_trial_with_report as read_trial_with_report

__all__ = [
    "opensim",
    "TrialFormatError",
    "TrialIssue",
    "TrialReport",
    "TrialWarning",
    "read_trial",
    "read_trial_with_report",
    "trial_columns",
    "write_trial",
]
