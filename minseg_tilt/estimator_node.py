"""Shared plumbing of the estimator nodes: imu/data_raw in, one tilt angle out."""

from collections.abc import Iterable, Sequence
import dataclasses
import struct
import threading
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
from minseg_tilt.core.estimators import EstimatorParams, PARAMETER_RANGES
from minseg_tilt.diagnostics import DiagnosticsPublisher, Finding, make_status, OK, WARN
from minseg_tilt.parameters import check, declare_all, Spec
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

TILT_QOS = QoSProfile(depth=10)
# Sensor-data QoS (best effort, volatile) with a queue deep enough for 0.2 s at 1 kHz, so a
# burst of service calls that holds the executor up does not cost samples.
IMU_QOS = QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT)
SKIP_WORDS = {'nonfinite': 'non-finite', 'zero_accel': 'zero acceleration',
              'nonpositive_dt': 'dt <= 0', 'gap': 'after a gap'}

BIAS_AND_TIMING_SPECS = (
    Spec('gyro_bias', 0.0, 'Gyro x bias subtracted from the rate (lab Preparation 8)',
         'rad/s', PARAMETER_RANGES['gyro_bias']),
    Spec('accel_bias_y', 0.0, 'Accelerometer y offset subtracted from a_y (lab Task 11)',
         'm/s^2', PARAMETER_RANGES['accel_bias_y']),
    Spec('accel_bias_z', 0.0, 'Accelerometer z offset subtracted from a_z (lab Task 11)',
         'm/s^2', PARAMETER_RANGES['accel_bias_z']),
    Spec('sample_time', 0.0, 'Fixed sample time Ts (the lab uses 0.04); 0 takes dt from the '
         'message stamps', 's', PARAMETER_RANGES['sample_time']),
    Spec('max_gap', 0.5, 'Longest stamp gap integrated over; a longer one restarts the time '
         'base', 's', PARAMETER_RANGES['max_gap']),
)
ALPHA_SPEC = Spec('alpha', 0.98, 'Complementary filter constant of lab eq. 3.2: 1 = gyro '
                  'only, 0 = accelerometer only', '', PARAMETER_RANGES['alpha'])


def seconds(stamp: Time) -> float:
    """Return a builtin_interfaces/Time as float seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


# sensor_msgs/Imu in plain CDR (what Fast DDS sends): a 4-byte encapsulation header, the
# stamp (int32 sec, uint32 nanosec), frame_id (uint32 length with the NUL, then the bytes),
# then, 8-byte aligned from the end of the header, the quaternion (4 doubles), its
# covariance (9), angular_velocity (3), its covariance (9) and linear_acceleration (3).
_CDR_BYTE_ORDER = {b'\x00\x01': '<', b'\x00\x00': '>'}  # CDR_LE, CDR_BE
_ANGULAR_VELOCITY = (4 + 9) * 8  # bytes after the alignment point
_LINEAR_ACCELERATION = _ANGULAR_VELOCITY + (3 + 9) * 8
_STAMP = {order: struct.Struct(order + 'iII') for order in '<>'}
_VECTOR = {order: struct.Struct(order + '3d') for order in '<>'}


def imu_sample(data: bytes) -> tuple[float, tuple, tuple]:
    """
    Return the stamp (s), angular velocity (rad/s) and acceleration (m/s²) of a serialized Imu.

    Reads only those fields from the CDR bytes, several times faster than building the
    whole message with its three covariance arrays; another encoding is deserialized.
    """
    order = _CDR_BYTE_ORDER.get(bytes(data[:2]))
    if order is None:
        msg = deserialize_message(data, Imu)
        w, a = msg.angular_velocity, msg.linear_acceleration
        return seconds(msg.header.stamp), (w.x, w.y, w.z), (a.x, a.y, a.z)
    sec, nanosec, id_length = _STAMP[order].unpack_from(data, 4)
    aligned = 4 + (12 + id_length + 7) // 8 * 8
    vector = _VECTOR[order]
    return (sec + nanosec * 1e-9, vector.unpack_from(data, aligned + _ANGULAR_VELOCITY),
            vector.unpack_from(data, aligned + _LINEAR_ACCELERATION))


class EstimatorNode(Node):
    """
    Run one core estimator on every ``imu/data_raw`` sample and publish its tilt (rad).

    Parameters change live: a new value applies from the next sample, without a reset.
    ``~/reset`` (std_srvs/Trigger) restarts the estimate. A report on ``/diagnostics`` every
    second gives the input rate and the samples skipped, by reason (see :meth:`diagnose`).
    """

    def __init__(self, node_name: str, estimator_class: type, topic: str,
                 specs: Iterable[Spec] = BIAS_AND_TIMING_SPECS, *, subscribe: bool = True,
                 **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        self._specs = tuple(specs)
        self._lock = threading.Lock()  # samples may come from the driver's reader thread
        values = declare_all(self, self._specs)
        self.estimator = estimator_class(self._params(values))
        self.received = 0
        self._last_report = (time.monotonic(), 0, dataclasses.asdict(self.estimator.skipped))
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._publisher = self.create_publisher(Float64, topic, TILT_QOS)
        self._output = Float64()  # refilled per sample: publish serialises it at once
        if subscribe:  # else the samples come through on_sample (the pipeline's driver)
            self.create_subscription(Imu, 'imu/data_raw', self._on_serialized_imu, IMU_QOS,
                                     raw=True)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.diagnostics = DiagnosticsPublisher(self, self.diagnose)

    def _params(self, values: dict) -> EstimatorParams:
        fields = {f.name for f in dataclasses.fields(EstimatorParams)}
        return EstimatorParams(**{k: v for k, v in values.items() if k in fields})

    def _current_values(self) -> dict:
        return {spec.name: self.get_parameter(spec.name).value for spec in self._specs}

    def _check_parameters(self, parameters) -> SetParametersResult:
        reason = check(self._specs, parameters)
        if reason is None:
            values = self._current_values()
            values.update({p.name: p.value for p in parameters if p.name in values})
            try:
                self._params(values)
            except (TypeError, ValueError) as error:
                reason = str(error)
        return SetParametersResult(successful=reason is None, reason=reason or '')

    def _apply_parameters(self, parameters) -> None:
        params = self._params(self._current_values())
        with self._lock:
            self.estimator.params = params

    @property
    def published(self) -> int:
        """Return how many angles were published: every sample received and not skipped."""
        return self.received - self.estimator.skipped.total

    def _on_serialized_imu(self, data: bytes) -> None:
        self.on_sample(*imu_sample(data))

    def on_sample(self, t: float, gyro: Sequence[float], accel: Sequence[float]) -> None:
        """Estimate from one sample: stamp t (s), gyro (rad/s), accel (m/s²), body frame."""
        with self._lock:
            self.received += 1
            self._estimate(t, gyro, accel)

    def _estimate(self, t: float, gyro: Sequence[float], accel: Sequence[float]) -> None:
        angle = self.estimator.update(t, gyro, accel)
        if angle is not None:
            self._output.data = angle
            self._publisher.publish(self._output)

    def _on_reset(self, request, response):
        with self._lock:
            self.estimator.reset()
        response.success = True
        response.message = 'estimate restarted'
        return response

    def diagnose(self) -> DiagnosticStatus:
        """
        Return the DiagnosticStatus of this estimator since the last report.

        WARN when no ``imu/data_raw`` sample arrived in the last period, or when samples
        were skipped (non-finite input, zero acceleration, dt <= 0, a gap); OK otherwise.
        """
        now = time.monotonic()
        skipped = dataclasses.asdict(self.estimator.skipped)
        then, received_before, skipped_before = self._last_report
        self._last_report = (now, self.received, skipped)
        rate = (self.received - received_before) / max(now - then, 1e-9)
        new = {reason: skipped[reason] - skipped_before[reason] for reason in skipped}
        findings = [Finding(OK, 'estimating')]
        if self.received == received_before:
            findings.append(Finding(WARN, 'no imu/data_raw samples in the last period'))
        if any(new.values()):
            reasons = ', '.join(f'{n} {SKIP_WORDS[reason]}' for reason, n in new.items() if n)
            findings.append(Finding(WARN, f'skipped {reasons}'))
        report = {'input_rate': rate, 'received': self.received, 'published': self.published,
                  'skipped': sum(skipped.values()),
                  **{f'skipped_{reason}': n for reason, n in skipped.items()}}
        return make_status(f'{self.get_name()}: tilt estimator', '', findings,
                           f'estimating at {rate:.1f} Hz', report)
