"""
Node ``kalman_estimator``: the tilt Kalman filter on ``tilt/kalman`` (rad).

Beside the tilt it publishes the x component of the gyro bias it has learned on
``tilt/kalman/gyro_bias`` (std_msgs/Float64, rad/s), so a user can watch it converge.
"""

import dataclasses

from minseg_tilt.core.compiled import COMPILED
from minseg_tilt.core.kalman import KALMAN_RANGES, KalmanParams, TiltKalman, warm_up
from minseg_tilt.estimator_node import BIAS_AND_TIMING_SPECS, EstimatorNode, TILT_QOS
from minseg_tilt.parameters import Spec
from minseg_tilt.spin import main_for
from std_msgs.msg import Float64

_DEFAULTS = KalmanParams()
KALMAN_SPECS = (
    Spec('gyro_bias', _DEFAULTS.gyro_bias, 'Gyro x bias the filter starts from (it learns the '
         'bias itself; applies at start and on ~/reset)', 'rad/s', KALMAN_RANGES['gyro_bias']),
    *(spec for spec in BIAS_AND_TIMING_SPECS if spec.name != 'gyro_bias'),
    Spec('gyro_noise_density', _DEFAULTS.gyro_noise_density, 'Gyro rate noise density '
         '(MPU-6050 datasheet: 0.005 deg/s/sqrt(Hz))', 'rad/s/sqrt(Hz)',
         KALMAN_RANGES['gyro_noise_density']),
    Spec('gyro_bias_walk', _DEFAULTS.gyro_bias_walk, 'Gyro bias random walk: how fast the '
         'bias may wander, which sets how fast it is learned', 'rad/s/sqrt(s)',
         KALMAN_RANGES['gyro_bias_walk']),
    Spec('accel_noise_density', _DEFAULTS.accel_noise_density, 'Accelerometer noise density '
         '(MPU-6050 datasheet: 400 ug/sqrt(Hz))', 'm/s^2/sqrt(Hz)',
         KALMAN_RANGES['accel_noise_density']),
    Spec('accel_lowpass_time', _DEFAULTS.accel_lowpass_time, 'Time constant of the '
         'accelerometer pre-filter, a low pass that turns with the gyro (rejects pushes, taps '
         'and vibration); 0 disables it', 's', KALMAN_RANGES['accel_lowpass_time']),
    Spec('rest_gyro_threshold', _DEFAULTS.rest_gyro_threshold, 'Rest detection: the gyro '
         'rate and its deviation from its low pass stay below this (VQF: 2 deg/s); 0 disables '
         'rest detection', 'rad/s', KALMAN_RANGES['rest_gyro_threshold']),
    Spec('rest_accel_threshold', _DEFAULTS.rest_accel_threshold, 'Rest detection: the '
         'accelerometer stays within this of its low pass (VQF: 0.5 m/s^2)', 'm/s^2',
         KALMAN_RANGES['rest_accel_threshold']),
    Spec('rest_time', _DEFAULTS.rest_time, 'Rest detection: how long both must hold before '
         'the gyro bias is learned from the resting gyro (VQF: 1.5 s)', 's',
         KALMAN_RANGES['rest_time']),
    Spec('rest_filter_time', _DEFAULTS.rest_filter_time, 'Rest detection: time constant of '
         'the gyro and accelerometer low pass (VQF: 0.5 s)', 's',
         KALMAN_RANGES['rest_filter_time']),
    Spec('bias_follow_time', _DEFAULTS.bias_follow_time, 'Before the first rest, the rest '
         'bias that turns the pre-filter follows the learned tilt-axis (x) bias with this time '
         'constant (a sensor that never rests); 0 = only rests set it', 's',
         KALMAN_RANGES['bias_follow_time']),
    Spec('accel_disturbance_time', _DEFAULTS.accel_disturbance_time, 'Correlation time of '
         'the acceleration not explained by gravity: the larger, the more the accelerometer '
         'weight falls while | |a| - g | is large (Task 8)', 's',
         KALMAN_RANGES['accel_disturbance_time']),
    Spec('disturbance_window', _DEFAULTS.disturbance_window, 'Averaging time of '
         '(|a| - g)^2, the disturbance power', 's', KALMAN_RANGES['disturbance_window']),
    Spec('gyro_scale_error', _DEFAULTS.gyro_scale_error, 'Gyro scale-factor error as a '
         'fraction of the rate (MPU-6050 datasheet: 3 %): while it exceeds what is not known '
         'of the bias, motion does not teach the bias; the prior of the learned scale, which '
         'stays within 3 times it; 0 = always learn the bias from motion, never the scale',
         '1', KALMAN_RANGES['gyro_scale_error']),
    Spec('scale_correlation_time', _DEFAULTS.scale_correlation_time, 'The gyro scale '
         'factor is learned from the accelerometer (within 3 x gyro_scale_error); the '
         'acceleration not explained by gravity counts as a disturbance of this correlation '
         'time, so the larger, the slower it teaches the scale; 0 = the scale is not learned',
         's', KALMAN_RANGES['scale_correlation_time']),
    Spec('drift_noise_factor', _DEFAULTS.drift_noise_factor, 'Where the gyro-propagated '
         'frame drifts from gravity faster than the accelerometer wanders (the pre-filtered '
         'accelerometer direction, compared 8 s and 32 s apart, moves more than 3 times as '
         'much at 32 s), the gains take the gyro noise density times this factor; 1 = the '
         'datasheet density always (the drift check off)', '1',
         KALMAN_RANGES['drift_noise_factor']),
    Spec('accel_gain_error', _DEFAULTS.accel_gain_error, 'Tolerance of each accelerometer '
         "axis's gain (MPU-6050 datasheet: 3 %), the prior of the gains learned from the "
         'size of the specific force averaged every 2 s in the gyro-propagated frame; 0 = '
         'the gains are not learned (a live change learns them anew)', '1',
         KALMAN_RANGES['accel_gain_error']),
    Spec('gyro_bias_sigma', _DEFAULTS.gyro_bias_sigma, 'Uncertainty of the gyro bias before '
         'any rest (MPU-6050 datasheet zero-rate tolerance: 20 deg/s); a rest measures it',
         'rad/s', KALMAN_RANGES['gyro_bias_sigma']),
    Spec('gyro_full_scale', _DEFAULTS.gyro_full_scale, 'Gyro full scale: a reading at it is '
         'clipped, a lower bound of the rate (Task 7); 0 = not known (gyro_clip_detection '
         'then finds it, or nothing is taken as clipped)', 'rad/s',
         KALMAN_RANGES['gyro_full_scale']),
    Spec('gyro_clip_detection', _DEFAULTS.gyro_clip_detection, 'With gyro_full_scale 0: '
         "find each axis side's clipping level (above 125 deg/s) from its largest reading "
         'repeated three times, or from five flat runs at its peak entered by a leap'),
    Spec('gravity', _DEFAULTS.gravity, 'Local gravity', 'm/s^2', KALMAN_RANGES['gravity']),
)


class KalmanEstimatorNode(EstimatorNode):
    """Estimate the tilt and the gyro bias with the Kalman filter of minseg_tilt.core.kalman."""

    def __init__(self, **kwargs) -> None:
        super().__init__('kalman_estimator', TiltKalman, 'tilt/kalman', KALMAN_SPECS, **kwargs)
        self._bias_publisher = self.create_publisher(Float64, 'tilt/kalman/gyro_bias', TILT_QOS)
        if not COMPILED:
            self.get_logger().warning(
                'numba is not installed: the Kalman filter runs as plain Python (the same '
                'numbers, about 3x the CPU per sample; pip install -r requirements.txt)')
        warm_up()   # compile (or load the cached kernel) now, not on the first sample

    def _params(self, values: dict) -> KalmanParams:
        fields = {f.name for f in dataclasses.fields(KalmanParams)}
        return KalmanParams(**{k: v for k, v in values.items() if k in fields})

    def _estimate(self, t: float, gyro, accel) -> None:
        angle = self.estimator.update(t, gyro, accel)
        if angle is not None:
            self._publisher.publish(Float64(data=angle))
            self._bias_publisher.publish(Float64(data=self.estimator.gyro_bias[0]))


main = main_for(KalmanEstimatorNode)


if __name__ == '__main__':
    main()
