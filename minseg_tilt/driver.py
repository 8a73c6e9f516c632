"""Node ``driver``: the MinSeg's serial stream to ``imu/data_raw`` (sensor_msgs/Imu, REP 145)."""

import dataclasses
import math
import os
import select
import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus
from minseg_tilt.core.device_clock import DeviceClock
from minseg_tilt.core.mounting import AxisRemap
from minseg_tilt.core.protocol import RawSample, SATURATION_COUNTS, StreamParser
from minseg_tilt.core.scaling import (accel_counts_per_m_s2, ACCEL_FULL_SCALES_G,
                                      gyro_counts_per_rad_s, GYRO_FULL_SCALES_DPS)
from minseg_tilt.diagnostics import (CRC_FAILURE_FRACTION, DiagnosticsPublisher, ERROR,
                                     Finding, make_status, NO_FRAME_TIMEOUT, OK,
                                     RATE_TOLERANCE, WARN)
from minseg_tilt.parameters import check, declare_all, Spec
from minseg_tilt.spin import main_for
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu
import serial

PROTOCOLS = ('auto', 'binary', 'csv', 'i2cdevlib')
READ_TIMEOUT = 0.05  # s; how long a read waits, and so how soon a stop or reopen is seen
READ_SIZE = 4096  # bytes taken per read at most

SPECS = (
    Spec('port', '/dev/ttyACM0', 'Serial device of the MinSeg (a symlink is fine)'),
    Spec('baud', 250000, 'Serial baud rate (the shipped firmware streams at 250000)', 'bit/s',
         (300, 4_000_000)),
    Spec('protocol', 'auto', 'Wire format; auto decides per frame or line', choices=PROTOCOLS),
    Spec('gyro_full_scale_dps', 250, 'Gyro full scale configured on the MPU-6050', 'deg/s',
         choices=GYRO_FULL_SCALES_DPS),
    Spec('accel_full_scale_g', 4, 'Accelerometer full scale configured on the MPU-6050', 'g',
         choices=ACCEL_FULL_SCALES_G),
    Spec('frame_id', 'imu_link', 'frame_id of the published messages'),
    Spec('axis_remap', 'x y z', 'Signed sensor axis for body x, y, z (lab Task 9), e.g. '
         '"-y x z"; must be a rotation'),
    Spec('angular_velocity_stddev', 0.0012, 'Gyro noise standard deviation for the covariance',
         'rad/s', (0.0, 10.0)),
    Spec('linear_acceleration_stddev', 0.04, 'Accelerometer noise standard deviation for the '
         'covariance', 'm/s^2', (0.0, 100.0)),
    Spec('nominal_rate', 100.0, 'Sample rate the board is set to; smooths arrival stamps of '
         'formats without a device clock', 'Hz', (1.0, 10000.0), read_only=True),
    Spec('reconnect_period', 1.0, 'Wait between attempts to open a missing port', 's',
         (0.01, 60.0)),
    Spec('no_frame_timeout', NO_FRAME_TIMEOUT, 'Bytes without a valid frame (or no bytes at '
         'all) for this long raise a WARN on /diagnostics', 's', (0.1, 60.0)),
)
REOPEN_ON = {'port', 'baud', 'protocol'}


def read_available(port: serial.Serial) -> bytes:
    """
    Return what the port has, waiting up to READ_TIMEOUT s for the first byte.

    One select and one read per wake-up: a frame that arrives whole is read whole (pyserial's
    ``read(1)`` then ``read(in_waiting)`` takes two rounds). A port that reports data but
    reads none has gone (a pulled cable): that raises SerialException.
    """
    ready, _, _ = select.select([port.fileno()], [], [], READ_TIMEOUT)
    if not ready:
        return b''
    data = os.read(port.fileno(), READ_SIZE)
    if not data:
        raise serial.SerialException('device reports readiness to read but returned no data '
                                     '(device disconnected?)')
    return data


class Conversion:
    """
    Raw counts to body-frame SI values, from the driver's parameters.

    The axis remap is a signed permutation, so each body component is one sensor count
    times a signed scale: no matrix product per sample. One Imu message is kept and
    refilled by :meth:`message` (publish serialises it at once), which saves building a
    message and its covariance arrays for every sample.
    """

    def __init__(self, values: dict) -> None:
        rad_s_per_count = 1.0 / gyro_counts_per_rad_s(values['gyro_full_scale_dps'])
        m_s2_per_count = 1.0 / accel_counts_per_m_s2(values['accel_full_scale_g'])
        matrix = AxisRemap.parse(values['axis_remap']).matrix
        axes = [int(np.flatnonzero(row)[0]) for row in matrix]
        signs = [float(row[axis]) for row, axis in zip(matrix, axes)]
        self.gyro_terms = tuple((axis, sign * rad_s_per_count)
                                for axis, sign in zip(axes, signs))
        self.accel_terms = tuple((axis, sign * m_s2_per_count)
                                 for axis, sign in zip(axes, signs))
        gyro_var = values['angular_velocity_stddev'] ** 2
        accel_var = values['linear_acceleration_stddev'] ** 2
        msg = Imu()
        msg.header.frame_id = values['frame_id']
        msg.orientation_covariance[0] = -1.0  # REP 145: no orientation estimate
        msg.angular_velocity_covariance = np.diag([gyro_var] * 3).ravel()
        msg.linear_acceleration_covariance = np.diag([accel_var] * 3).ravel()
        self._msg = msg
        self._gyro_var = gyro_var
        # a clipped axis (Task 7) reads at least full scale, how much more is not known: its
        # variance becomes the full-scale rate squared, rad²/s²
        self.clipped_var = math.radians(values['gyro_full_scale_dps']) ** 2
        self._marked = False

    def message(self, sample: RawSample, stamp: float) -> Imu:
        """Return the Imu message of one sample stamped ``stamp`` (s); valid until the next."""
        msg = self._msg
        sec = math.floor(stamp)
        msg.header.stamp.sec = sec
        msg.header.stamp.nanosec = min(int((stamp - sec) * 1e9), 999_999_999)
        gyro, accel = sample.gyro, sample.accel
        (gx, sx), (gy, sy), (gz, sz) = self.gyro_terms
        w = msg.angular_velocity
        w.x, w.y, w.z = gyro[gx] * sx, gyro[gy] * sy, gyro[gz] * sz
        (ax, tx), (ay, ty), (az, tz) = self.accel_terms
        a = msg.linear_acceleration
        a.x, a.y, a.z = accel[ax] * tx, accel[ay] * ty, accel[az] * tz
        if sample.saturated or self._marked:
            self._mark_clipped(gyro, (gx, gy, gz))
        return msg

    def _mark_clipped(self, gyro: tuple[int, int, int], sources: tuple[int, int, int]) -> None:
        """Give each body axis read from a saturated count the clipped variance, else restore."""
        covariance = self._msg.angular_velocity_covariance
        self._marked = False
        for i, source in enumerate(sources):
            clipped = gyro[source] in SATURATION_COUNTS
            covariance[4 * i] = self.clipped_var if clipped else self._gyro_var
            self._marked |= clipped


class DriverNode(Node):
    """
    Read the MinSeg's serial stream on a thread of its own and publish ``imu/data_raw``.

    The executor stays free for parameter and other services. A port that cannot be opened
    or that vanishes gives one log line and is retried every ``reconnect_period`` s.
    Every parameter but ``nominal_rate`` (read-only: the device clock is built on it)
    changes live. ``port``, ``baud`` and ``protocol`` reopen the port when their value
    changes; the others apply from the next sample. A report on ``/diagnostics`` every
    second gives the link's health (see :meth:`diagnose`).
    """

    def __init__(self, **kwargs) -> None:
        super().__init__('driver', **kwargs)
        values = declare_all(self, SPECS)
        self._conversion = Conversion(values)
        self.protocol = values['protocol']
        self.parser = StreamParser(self.protocol)
        self.clock = DeviceClock(values['nominal_rate'])
        self.connected = False
        self.last_error = ''
        self.bytes_read = 0
        self.reconnects = 0  # opens after the first one
        self._opens = 0
        self._opened = {name: values[name] for name in REOPEN_ON}
        self._opened_at = time.monotonic()
        self._bytes_at = self._opened_at  # monotonic s of the last bytes read
        self._junk_since: float | None = None  # first bytes read since the last valid frame
        self._last_report = (self._opened_at, self.parser,
                             dataclasses.asdict(self.parser.counters), 0)
        self._reopen = threading.Event()
        self._stop = threading.Event()
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.publisher = self.create_publisher(Imu, 'imu/data_raw', qos_profile_sensor_data)
        # In-process consumers of every published sample, called as (stamp s, gyro rad/s,
        # accel m/s²) on the reader thread: how ``pipeline`` feeds its estimators.
        self.listeners: list = []
        self._reader = threading.Thread(target=self._read_forever, name='minseg_serial',
                                        daemon=True)
        self.context.on_shutdown(self._stop.set)  # Ctrl-C: the reader stops first
        self._reader.start()
        self.diagnostics = DiagnosticsPublisher(self, self.diagnose)

    def _values(self, parameters=()) -> dict:
        values = {spec.name: self.get_parameter(spec.name).value for spec in SPECS}
        values.update({p.name: p.value for p in parameters if p.name in values})
        return values

    def _check_parameters(self, parameters) -> SetParametersResult:
        reason = check(SPECS, parameters)
        if reason is None:
            try:
                Conversion(self._values(parameters))
            except ValueError as error:
                reason = str(error)
        return SetParametersResult(successful=reason is None, reason=reason or '')

    def _apply_parameters(self, parameters) -> None:
        values = self._values()
        self._conversion = Conversion(values)
        if any(values[name] != self._opened[name] for name in REOPEN_ON):
            self._reopen.set()

    def _read_forever(self) -> None:
        port = None
        reported = None
        while not self._stop.is_set():
            if port is None:
                port, error = self._open()
                if port is None:
                    if error != reported:
                        self.get_logger().warn(
                            f'{error}; retrying every {self._reconnect_period():g} s')
                        reported = error
                    self._stop.wait(self._reconnect_period())
                    continue
                reported = None
            try:
                data = read_available(port)
            except (serial.SerialException, OSError) as error:
                self._lost(port, f'lost {port.port}: {error}')
                port = None
                continue
            if self._reopen.is_set():
                self._close(port)
                port = None
                continue
            if data:
                self._received(data)
        if port is not None:
            self._close(port)

    def _reconnect_period(self) -> float:
        return self.get_parameter('reconnect_period').value

    def _open(self):
        values = self._values()
        self._reopen.clear()
        try:
            port = serial.Serial(values['port'], values['baud'], timeout=READ_TIMEOUT)
        except (serial.SerialException, OSError, ValueError) as error:
            self.last_error = f'cannot open {values["port"]}: {error}'
            return None, self.last_error
        self._opened = {name: values[name] for name in REOPEN_ON}
        self._opened_at = self._bytes_at = time.monotonic()
        self._junk_since = None
        if values['protocol'] != self.protocol:
            self.protocol = values['protocol']
            self.parser = StreamParser(self.protocol)
        else:
            self.parser.reset()
        self.clock.reanchor()
        self.connected = True
        self.reconnects = self._opens
        self._opens += 1
        self.get_logger().info(
            f'reading {values["port"]} at {values["baud"]} baud, protocol {values["protocol"]}')
        return port, ''

    def _lost(self, port, message: str) -> None:
        self.last_error = message
        if not self._stop.is_set() and self.context.ok():
            self.get_logger().warn(message)
        self._close(port)

    def _close(self, port) -> None:
        self.connected = False
        try:
            port.close()
        except (serial.SerialException, OSError):
            pass

    def _received(self, data: bytes) -> None:
        now = time.monotonic()
        self.bytes_read += len(data)
        self._bytes_at = now
        samples = self.parser.feed(data)
        if samples:
            self._junk_since = None
        elif self._junk_since is None:
            self._junk_since = now
        self._publish(samples)

    def _publish(self, samples: list[RawSample]) -> None:
        for text in self.parser.pop_messages():
            self.get_logger().info(f'board says: {text}')
        if not samples:
            return
        arrival = self.get_clock().now().nanoseconds * 1e-9
        conversion = self._conversion
        try:
            for sample in samples:
                stamp = self.clock.stamp(arrival, sample.t_us)
                msg = conversion.message(sample, stamp)
                self.publisher.publish(msg)
                if self.listeners:
                    w, a = msg.angular_velocity, msg.linear_acceleration
                    for listener in self.listeners:
                        listener(stamp, (w.x, w.y, w.z), (a.x, a.y, a.z))
        except _rclpy.RCLError:
            if self.context.ok():
                raise
            self._stop.set()  # the context went down between the check and the publish

    def diagnose(self) -> DiagnosticStatus:
        """
        Return the DiagnosticStatus of the serial link since the last report.

        ERROR: the port is not open. WARN: bytes but no valid frame for ``no_frame_timeout``
        s (wrong baud rate or protocol), no bytes at all for as long, samples lost, CRC
        failures above CRC_FAILURE_FRACTION of the frames, a measured rate more than
        RATE_TOLERANCE off ``nominal_rate``, saturated gyro samples or a board reset in the
        last period. OK otherwise.
        """
        now = time.monotonic()
        parser = self.parser
        counters = dataclasses.asdict(parser.counters)
        resets = self.clock.resets
        then, parser_before, before, resets_before = self._last_report
        self._last_report = (now, parser, counters, resets)
        if parser is not parser_before:  # a protocol change made a new parser
            before = dict.fromkeys(counters, 0)
        new = {key: counters[key] - before[key] for key in counters}
        elapsed = max(now - then, 1e-9)
        rate = new['frames'] / elapsed
        values = self._values()
        nominal = values['nominal_rate']
        findings = list(self._link_findings(now, values['no_frame_timeout']))
        if self.connected and new['frames']:
            findings += self._stream_findings(new, rate, nominal, resets - resets_before)
        report = {
            'port': values['port'], 'baud': values['baud'], 'connected': self.connected,
            'protocol': values['protocol'], 'detected': self.parser.detected or 'none',
            'rate': rate, 'nominal_rate': nominal, 'bytes_read': self.bytes_read,
            'reconnects': self.reconnects,
            **counters, 'device_resets': resets, 'last_error': self.last_error or 'none'}
        return make_status(f'{self.get_name()}: MinSeg serial link', values['port'], findings,
                           f'streaming at {rate:.1f} Hz', report)

    def _link_findings(self, now: float, timeout: float):
        if not self.connected:
            yield Finding(ERROR, f'not connected: {self.last_error or "port not open yet"}')
            return
        junk_since = self._junk_since
        if junk_since is not None and now - junk_since >= timeout:
            yield Finding(WARN, f'bytes arrive but no valid frame for {now - junk_since:.1f} s: '
                          'wrong baud rate or protocol?')
        elif now - self._bytes_at >= timeout:
            yield Finding(WARN, f'port open but no bytes for {now - self._bytes_at:.1f} s: '
                          'is the board streaming?')

    def _stream_findings(self, new: dict, rate: float, nominal: float, resets: int):
        if new['samples_lost']:
            yield Finding(WARN, f'{new["samples_lost"]} samples lost (sequence gaps)')
        if new['crc_failures'] > CRC_FAILURE_FRACTION * new['frames']:
            yield Finding(WARN, f'{new["crc_failures"]} CRC failures in {new["frames"]} frames')
        if abs(rate - nominal) > RATE_TOLERANCE * nominal:
            yield Finding(WARN, f'sample rate {rate:.1f} Hz, nominal_rate is {nominal:g} Hz')
        if new['saturated']:
            yield Finding(WARN, f'{new["saturated"]} gyro samples saturated: raise '
                          'gyro_full_scale_dps')
        if resets:
            yield Finding(WARN, f'board reset {resets} time(s): device clock re-anchored')
        yield Finding(OK, 'streaming')

    def destroy_node(self) -> None:
        """Stop the reader thread and release the port, then destroy the node."""
        self._stop.set()
        self._reader.join(timeout=2.0)
        super().destroy_node()


main = main_for(DriverNode)


if __name__ == '__main__':
    main()
