"""Sensor calibration: still periods, gyroscope bias, Ferraris, magnetometer ellipsoid, records.

Typical use::

    from jaxmocap import calibrate
    res = calibrate.ferraris_from_trial(session)              # 6 poses + 3 rotations
    fit = calibrate.fit_magnetometer(sweep.sensors["imu"].mag)  # hard/soft iron (optimistix)
    m = calibrate.apply_mag(fit.calibration, sweep.sensors["imu"].mag)
    al = calibrate.fit_mag_alignment(gyr_calibrated, m, sampling_rate_hz)  # mag axes -> gyro axes
    rec = calibrate.SensorRecord.create("unit-07", acc=res.acc_calibration(),
                                        gyr=res.gyr_calibration(),
                                        mag=calibrate.with_alignment(fit.calibration, al))
    calibrate.write_record("calibration/sensors/unit-07.toml", rec)
    trial = calibrate.apply_calibration(trial, calibrate.read_records("calibration/sensors"))

Models and the record schema: :mod:`jaxmocap.calibrate._models`, ``calibration/README.md``.
"""

from ._chain_loss import CHAIN_PARAMETERS as CHAIN_PARAMETERS
from ._chain_loss import ChainFit as ChainFit
from ._chain_loss import ChainLossConfig as ChainLossConfig
from ._chain_loss import ChainParams as ChainParams
from ._chain_loss import ChainPrior as ChainPrior
from ._chain_loss import ChainWalk as ChainWalk
from ._chain_loss import chain_distances as chain_distances
from ._chain_loss import chain_made_targets as chain_made_targets
from ._chain_loss import chain_prior as chain_prior
from ._chain_loss import chain_residuals as chain_residuals
from ._chain_loss import fit_chain as fit_chain
from ._chain_loss import fit_chains as fit_chains
from ._chain_loss import flatten_chain_params as flatten_chain_params
from ._chain_loss import identifiability_note as identifiability_note
from ._chain_loss import prepare_chain_walk as prepare_chain_walk
from ._chain_loss import stack_chain_walks as stack_chain_walks
from ._chain_loss import unflatten_chain_params as unflatten_chain_params
from ._ferraris import FERRARIS_SECTIONS as FERRARIS_SECTIONS
from ._ferraris import FerrarisResult as FerrarisResult
from ._ferraris import acc_six_pose as acc_six_pose
from ._ferraris import ferraris_calibrate as ferraris_calibrate
from ._ferraris import ferraris_from_trial as ferraris_from_trial
from ._ferraris import ferraris_quality as ferraris_quality
from ._ferraris import section_labels as section_labels
from ._ferraris import six_pose_labels as six_pose_labels
from ._fk_error import FK_ERROR_FORMAT as FK_ERROR_FORMAT
from ._fk_error import FkErrorModel as FkErrorModel
from ._fk_error import fit_fk_error_model as fit_fk_error_model
from ._fk_error import fk_error_nll as fk_error_nll
from ._fk_error import read_fk_error_model as read_fk_error_model
from ._fk_error import write_fk_error_model as write_fk_error_model
from ._limb_fit import LimbFit as LimbFit
from ._limb_fit import fit_limb_lengths as fit_limb_lengths
from ._limb_posterior import LimbPosterior as LimbPosterior
from ._limb_posterior import sample_limb_lengths as sample_limb_lengths
from ._limb_propagation import LengthPropagation as LengthPropagation
from ._limb_propagation import propagate_lengths as propagate_lengths
from ._limbs import LimbData as LimbData
from ._limbs import LimbModel as LimbModel
from ._limbs import LimbPrior as LimbPrior
from ._limbs import limb_data as limb_data
from ._limbs import limb_data_from_result as limb_data_from_result
from ._limbs import limb_log_posterior as limb_log_posterior
from ._limbs import limb_parameter_names as limb_parameter_names
from ._limbs import limb_residuals as limb_residuals
from ._limbs import stature_prior as stature_prior
from ._limbs import theta_to_skeleton as theta_to_skeleton
from ._mag_align import MagAlignment as MagAlignment
from ._mag_align import fit_mag_alignment as fit_mag_alignment
from ._mag_align import with_alignment as with_alignment
from ._magnetometer import MagFit as MagFit
from ._magnetometer import ellipsoid_fit_algebraic as ellipsoid_fit_algebraic
from ._magnetometer import field_norm_spread as field_norm_spread
from ._magnetometer import fit_magnetometer as fit_magnetometer
from ._magnetometer import mag_residuals as mag_residuals
from ._magnetometer import magnetometer_quality as magnetometer_quality
from ._models import AccCalibration as AccCalibration
from ._models import GyrCalibration as GyrCalibration
from ._models import MagCalibration as MagCalibration
from ._models import apply_acc as apply_acc
from ._models import apply_gyr as apply_gyr
from ._models import apply_mag as apply_mag
from ._records import RECORD_FORMAT as RECORD_FORMAT
from ._records import SensorRecord as SensorRecord
from ._records import apply_calibration as apply_calibration
from ._records import apply_record as apply_record
from ._records import read_record as read_record
from ._records import read_records as read_records
from ._records import write_record as write_record
from ._still import GyrBias as GyrBias
from ._still import detect_still as detect_still
from ._still import gyro_bias as gyro_bias
from ._still import gyro_bias_from_still_start as gyro_bias_from_still_start
from ._still import still_segments as still_segments
from ._subject import CalibrationWalk as CalibrationWalk
from ._subject import SubjectFit as SubjectFit
from ._subject import SubjectFitConfig as SubjectFitConfig
from ._subject import SubjectPrior as SubjectPrior
from ._subject import fit_subject as fit_subject
from ._subject import fit_subjects as fit_subjects
from ._subject import fk_distance_residual as fk_distance_residual
from ._subject import leg_identifiability as leg_identifiability
from ._subject import prepare_walk as prepare_walk
from ._subject import stack_walks as stack_walks
from ._subject import subject_prior as subject_prior
from ._subject import subject_residuals as subject_residuals
from ._subject import walk_distances as walk_distances
from ._subject_posterior import SubjectPosterior as SubjectPosterior
from ._subject_posterior import subject_log_posterior as subject_log_posterior
from ._subject_posterior import subject_posterior as subject_posterior
from ._subject_record import SUBJECT_RECORD_FORMAT as SUBJECT_RECORD_FORMAT
from ._subject_record import SubjectRecord as SubjectRecord
from ._subject_record import apply_subject as apply_subject
from ._subject_record import read_subject_record as read_subject_record
from ._subject_record import subject_record as subject_record
from ._subject_record import write_subject_record as write_subject_record

__all__ = [name for name in dir() if not name.startswith("_")]
