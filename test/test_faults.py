"""
Faults a lab bench throws at the live path, on real pseudo-terminals and real nodes.

Noise and bit flips, text streams cut and padded, the cable pulled 20 times, a board reset,
a wrong baud rate, a stray publisher and parameter abuse. Ctrl-C is in test_shutdown.py.
"""

import fcntl
import math
import os
import struct
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from minseg_tilt.accel_estimator import AccelEstimatorNode
from minseg_tilt.complementary_estimator import ComplementaryEstimatorNode
from minseg_tilt.core.estimators import AccelTilt, ComplementaryFilter, GyroIntegrator
from minseg_tilt.core.protocol import encode_frame, format_csv, format_i2cdevlib, RawSample
from minseg_tilt.driver import DriverNode
from minseg_tilt.gyro_estimator import GyroEstimatorNode
from minseg_tilt.pty_board import PtyBoard
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import wait_for
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64

BEST_EFFORT = QoSProfile(depth=10000, reliability=ReliabilityPolicy.BEST_EFFORT)
ESTIMATORS = [(GyroEstimatorNode, GyroIntegrator, 'tilt/gyro'),
              (AccelEstimatorNode, AccelTilt, 'tilt/accel'),
              (ComplementaryEstimatorNode, ComplementaryFilter, 'tilt/complementary')]
SYNC_FIRST = 0xA5
TCGETS2 = 0x802C542A  # Linux ioctl: struct termios2, with the line speed in bit/s


def sample(k: int, start_us: int = 5_000_000, seq0: int = 0) -> RawSample:
    """Return sample k of a board rocking about x at 100 Hz (raw counts, ±4 g, ±250 °/s)."""
    angle = 0.3 * math.sin(0.05 * k)  # rad; its rate is 1.5 cos(0.05 k) rad/s
    rate_counts = 1.5 * math.cos(0.05 * k) * 32768 / math.radians(250.0)
    return RawSample(accel=(12, round(8192 * math.sin(angle)), round(8192 * math.cos(angle))),
                     gyro=(round(rate_counts), -4, 3), temp=-1500,
                     seq=(seq0 + k) % 65536, t_us=(start_us + 10_000 * k) % 2 ** 32)


@pytest.fixture
def board(tmp_path):
    with PtyBoard(link=str(tmp_path / 'minseg')) as pty:
        yield pty


def start_driver(ros, board, **parameters):
    values = {'port': board.link, 'reconnect_period': 0.02, 'protocol': 'binary',
              **parameters}
    node = ros.start(DriverNode, parameter_overrides=[Parameter(k, value=v)
                                                      for k, v in values.items()])
    assert wait_for(lambda: node.connected), 'driver did not open the pseudo-terminal'
    return node


def wait_matched(driver, subscribers: int) -> None:
    """Wait until imu/data_raw of the driver reaches ``subscribers`` subscriptions."""
    assert wait_for(lambda: driver.publisher.get_subscription_count() >= subscribers)


def write_paced(board, data: bytes, chunk: int = 500) -> None:
    """Write data in chunks a 115200-baud line could carry, so the pty never overflows."""
    for k in range(0, len(data), chunk):
        assert board.write(data[k:k + chunk]) == len(data[k:k + chunk])
        time.sleep(0.004)


class Streamer:
    """Write frames of :func:`sample` into a board on a thread at ``rate`` Hz until stopped."""

    def __init__(self, board: PtyBoard, rate: float = 200.0, make=None) -> None:
        self.sent = 0
        self.written = 0
        self._make = make or (lambda k: encode_frame(sample(k)))
        self._board = board
        self._period = 1.0 / rate
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            if self._board.write(self._make(self.sent)):
                self.written += 1
            self.sent += 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def seconds(msg: Imu) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def arrays(messages: list[Imu]):
    t = np.array([seconds(m) for m in messages])
    gyro = np.array([(m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z)
                     for m in messages])
    accel = np.array([(m.linear_acceleration.x, m.linear_acceleration.y,
                       m.linear_acceleration.z) for m in messages])
    return t, gyro, accel


def test_every_intact_frame_survives_noise_and_bit_flips_and_counters_match(ros, board):
    driver = start_driver(ros, board)
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    wait_matched(driver, 1)
    rng = np.random.default_rng(11)
    stream, kept = bytearray(), []
    garbage = flipped = flip_runs = 0
    previous_flipped = False
    for k in range(1500):
        if rng.random() < 0.05:  # a burst of 1..40 noise bytes before one frame in 20
            noise = bytes(b for b in rng.integers(0, 256, rng.integers(1, 41)) if b != SYNC_FIRST)
            stream += noise
            garbage += len(noise)
        frame = bytearray(encode_frame(sample(k)))
        if k > 0 and rng.random() < 0.02:  # one frame in 50 gets one bit flipped after the
            bit = rng.integers(3 * 8, 25 * 8)  # sync and version: its CRC must catch it
            frame[bit // 8] ^= 1 << (bit % 8)
            if SYNC_FIRST not in frame[1:]:  # no false sync inside: counts stay exact
                stream += frame
                flipped += 1
                flip_runs += not previous_flipped
                previous_flipped = True
                continue
            frame[bit // 8] ^= 1 << (bit % 8)
        stream += frame
        kept.append(sample(k))
        previous_flipped = False
    write_paced(board, bytes(stream))
    assert wait_for(lambda: len(received) >= len(kept)), f'{len(received)} of {len(kept)}'
    counters = driver.parser.counters
    assert counters.frames == len(kept) == len(received)
    assert counters.crc_failures == flipped > 10
    assert counters.bad_version == 0
    assert counters.skipped_bytes == garbage + 25 * flipped
    assert counters.samples_lost == flipped and counters.seq_gaps == flip_runs
    scale = 4 * 9.80665 / 32768
    got = np.array([(m.linear_acceleration.y, m.linear_acceleration.z) for m in received])
    np.testing.assert_allclose(got, np.array([s.accel[1:] for s in kept]) * scale, rtol=1e-12)


@pytest.mark.parametrize('protocol,fmt', [('csv', format_csv), ('i2cdevlib', format_i2cdevlib),
                                          ('auto', format_csv)])
def test_text_stream_from_mid_line_with_banner_crlf_mix_and_overlong_lines(
        ros, board, protocol, fmt):
    driver = start_driver(ros, board, protocol=protocol)
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    wait_matched(driver, 1)
    sent = [sample(k) for k in range(300)]
    lines = [fmt(s) for s in sent]
    for k in range(0, 300, 3):  # a third of the lines with CRLF, a third with LF
        lines[k] = lines[k].rstrip(b'\r\n') + (b'\r\n' if k % 2 else b'\n')
    stream = bytearray(b'92,-31\n')  # the tail of a line the driver came in on
    stream += b'MinSeg IMU streamer\r\nMPU-6050 connection successful\n#rate 100 Hz\n'
    junk = 2 + 1  # the tail and two banner lines (the '#' line is a message)
    for k, line in enumerate(lines):
        if k in (100, 200):
            stream += b'1,' * 400 + b'\n'  # an overlong line, discarded as it comes
            junk += 1
        stream += line
    write_paced(board, bytes(stream), chunk=97)
    assert wait_for(lambda: len(received) >= len(sent)), f'{len(received)} of {len(sent)}'
    assert driver.parser.counters.frames == len(sent) == len(received)
    assert driver.parser.counters.skipped_lines == junk
    scale = math.radians(250.0) / 32768
    got = np.array([m.angular_velocity.x for m in received])
    np.testing.assert_allclose(got, [s.gyro[0] * scale for s in sent], rtol=1e-12)


def test_twenty_unplugs_while_streaming_keep_stamps_increasing_and_estimates_going(
        ros, board):
    driver = start_driver(ros, board, reconnect_period=0.01)
    node = ros.start(ComplementaryEstimatorNode)
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    tilt = ros.collect(Float64, 'tilt/complementary', BEST_EFFORT)
    wait_matched(driver, 2)
    streamer = Streamer(board, rate=500.0)
    try:
        for _ in range(20):
            before = len(received)
            assert wait_for(lambda: len(received) >= before + 20), 'stream did not resume'
            board.unplug()
            assert wait_for(lambda: not driver.connected), 'unplug not noticed'
            board.replug()
            assert wait_for(lambda: driver.connected), 'no reconnect'
        before, outputs = len(received), len(tilt)
        assert wait_for(lambda: len(received) >= before + 50 and len(tilt) >= outputs + 50)
    finally:
        streamer.stop()
    stamps = [seconds(m) for m in received]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), 'a stamp went backwards'
    assert driver.reconnects == 20
    time.sleep(0.2)  # let the last bytes in the pty reach the driver
    assert wait_for(lambda: driver.parser.counters.frames == len(received) == node.received
                    and len(tilt) == node.published)
    assert node.estimator.skipped.total == 0
    # The board kept sampling while unplugged: the filter integrates across every gap.
    t, gyro, accel = arrays(received)
    expected = ComplementaryFilter.batch(t, gyro, accel, node.estimator.params)
    np.testing.assert_allclose([m.data for m in tilt], expected, rtol=0, atol=1e-12)


def test_board_reset_restarts_seq_and_clock_but_stamps_and_estimates_continue(ros, board):
    driver = start_driver(ros, board)
    nodes = [ros.start(cls) for cls, _, _ in ESTIMATORS]
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    tilts = [ros.collect(Float64, topic, BEST_EFFORT) for _, _, topic in ESTIMATORS]
    wait_matched(driver, 4)
    frames = [encode_frame(sample(k, start_us=900_000_000)) for k in range(200)]
    frames += [encode_frame(sample(k, start_us=40_000)) for k in range(200)]  # power-on again
    for k in range(0, 400, 4):  # paced by delivery, so a loaded machine drops nothing
        board.write(b''.join(frames[k:k + 4]))
        assert wait_for(lambda: len(received) >= k + 4 and all(len(t) >= k + 4 for t in tilts))
    stamps = np.array([seconds(m) for m in received])
    assert np.all(np.diff(stamps) > 0)
    assert driver.clock.resets == 1
    assert driver.parser.counters.samples_lost == 0 and driver.parser.counters.seq_gaps == 1
    t, gyro, accel = arrays(received)
    for node, (_, estimator, _), out in zip(nodes, ESTIMATORS, tilts):
        expected = estimator.batch(t, gyro, accel, node.estimator.params)
        np.testing.assert_allclose([m.data for m in out], expected, rtol=0, atol=1e-12)
        assert node.estimator.skipped.total == 0


def line_speed(path: str) -> int:
    """Return the line speed (bit/s) the reader of a pseudo-terminal has set on it."""
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        settings = fcntl.ioctl(fd, TCGETS2, bytes(44))
    finally:
        os.close(fd)
    return struct.unpack('4IB19s2I', settings)[-1]


def test_wrong_baud_warns_and_ros2_param_set_recovers(ros, board):
    board_baud = 250_000
    diagnostics = ros.collect(DiagnosticArray, '/diagnostics')
    driver = start_driver(ros, board, baud=115_200, no_frame_timeout=1.0)
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    rng = np.random.default_rng(3)
    path = board.path

    def uart(k: int) -> bytes:
        # A UART read at the wrong speed turns every frame into bytes that are not frames.
        if line_speed(path) != board_baud:
            return rng.integers(0, 256, 25, dtype=np.uint8).tobytes()
        return encode_frame(sample(k))
    streamer = Streamer(board, rate=100.0, make=uart)
    try:
        def warned() -> bool:
            return any(s.level == DiagnosticStatus.WARN and 'no valid frame' in s.message
                       and 'baud' in s.message for a in list(diagnostics) for s in a.status
                       if s.hardware_id == board.link)
        assert wait_for(warned), 'no WARN about bytes without frames'
        assert not received and driver.parser.counters.skipped_bytes > 0
        result = ros.set_parameters('driver', [Parameter('baud', value=board_baud)])[0]
        assert result.successful, result.reason
        assert wait_for(lambda: len(received) >= 100), 'no frames after the baud was set'
        mark = len(diagnostics)
        assert wait_for(lambda: any(s.level == DiagnosticStatus.OK and s.hardware_id == board.link
                                    for a in diagnostics[mark:] for s in a.status))
    finally:
        streamer.stop()


def stray(t: float, accel=(0.0, 0.0, 9.8), gyro=(0.0, 0.0, 0.0)) -> Imu:
    msg = Imu()
    msg.header.frame_id = 'stray'
    msg.header.stamp.sec = math.floor(t)
    msg.header.stamp.nanosec = int((t - math.floor(t)) * 1e9)
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = gyro
    a = msg.linear_acceleration
    a.x, a.y, a.z = accel
    return msg


def test_stray_publisher_samples_are_skipped_counted_and_leave_the_estimates_right(
        ros, board):
    driver = start_driver(ros, board)
    nodes = [ros.start(cls) for cls, _, _ in ESTIMATORS]
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    tilts = [ros.collect(Float64, topic, BEST_EFFORT) for _, _, topic in ESTIMATORS]
    publisher = ros.publisher(Imu, 'imu/data_raw')
    wait_matched(driver, 4)
    assert wait_for(lambda: publisher.get_subscription_count() >= 4)
    nan, inf = math.nan, math.inf
    kinds = [  # (make a stray from the newest stamp, skip reason it must be counted under)
        (lambda t: stray(t + 0.001, accel=(0.0, nan, 9.8), gyro=(nan, 0.0, 0.0)), 'nonfinite'),
        (lambda t: stray(t + 0.001, accel=(0.0, inf, -inf), gyro=(inf, 0.0, 0.0)), 'nonfinite'),
        (lambda t: stray(t + 0.001, accel=(0.0, 0.0, 0.0)), 'zero_accel'),
        (lambda t: stray(t - 100.0), 'nonpositive_dt'),
        (lambda t: stray(t + 1e6), 'gap'),
    ]
    frames = [encode_frame(sample(k)) for k in range(400)]
    sent = {reason: 0 for _, reason in kinds}

    def every_node_has(count: int) -> bool:
        return len(received) == count and all(node.received == count for node in nodes)

    # The strays and the driver's samples come from two publishers, whose relative order DDS
    # does not keep: each stray is sent once every node has the newest sample, and the next
    # frames once every node has the stray, so the skip reasons do not depend on the load.
    for k in range(0, 400, 2):
        board.write(frames[k] + frames[k + 1])
        assert wait_for(lambda: every_node_has(k + 2 + sum(sent.values())))
        clean = [m for m in list(received) if m.header.frame_id != 'stray']
        if 40 <= k < 360 and clean:
            make, reason = kinds[(k // 2) % len(kinds)]
            publisher.publish(make(seconds(clean[-1])))
            sent[reason] += 1
            assert wait_for(lambda: every_node_has(k + 2 + sum(sent.values())))
    is_clean = np.array([m.header.frame_id != 'stray' for m in received])
    assert is_clean.sum() == 400
    t, gyro, accel = arrays(received)
    for node, (_, estimator, _), out in zip(nodes, ESTIMATORS, tilts):
        skipped = node.estimator.skipped
        # The gyro integrator looks at no acceleration, so zero acceleration is fine for it.
        zero_accel = 0 if estimator is GyroIntegrator else sent['zero_accel']
        assert skipped.zero_accel == zero_accel
        assert skipped.nonfinite == sent['nonfinite']
        assert skipped.nonpositive_dt == sent['nonpositive_dt']
        assert skipped.gap == sent['gap']
        expected = estimator.batch(t, gyro, accel, node.estimator.params)
        # the node has handled every sample; its last estimates may still be on their way
        assert wait_for(lambda: len(out) == np.count_nonzero(~np.isnan(expected)))
        angles = np.array([m.data for m in out])
        assert np.all(np.isfinite(angles))
        np.testing.assert_allclose(angles, expected[~np.isnan(expected)], rtol=0, atol=1e-12)
        if estimator is not GyroIntegrator:  # for these every stray was skipped: as if
            clean = estimator.batch(t[is_clean], gyro[is_clean], accel[is_clean])  # unsent
            np.testing.assert_allclose(expected[is_clean], clean, rtol=0, atol=1e-12)


BAD_DRIVER_VALUES = [
    ('baud', 'fast'), ('baud', 1.5), ('baud', 0), ('baud', 10 ** 9),
    ('protocol', 'nmea'), ('protocol', 7), ('port', 3),
    ('gyro_full_scale_dps', 300), ('accel_full_scale_g', 3.0),
    ('axis_remap', 'x x z'), ('axis_remap', 'y x z'), ('frame_id', 1.0),
    ('angular_velocity_stddev', math.nan), ('angular_velocity_stddev', -1.0),
    ('linear_acceleration_stddev', math.inf), ('reconnect_period', 0.0),
    ('reconnect_period', 'soon'), ('no_frame_timeout', math.nan), ('nominal_rate', 1000.0),
    ('no_such_parameter', 1),
]
GOOD_DRIVER_VALUES = [('frame_id', 'imu_link'), ('angular_velocity_stddev', 0.002),
                      ('baud', 250000), ('protocol', 'binary'), ('reconnect_period', 0.02)]
BAD_ESTIMATOR_VALUES = [('alpha', math.nan), ('alpha', 1.5), ('alpha', 'high'), ('alpha', 1),
                        ('max_gap', 0.0), ('gyro_bias', math.inf), ('sample_time', -0.04),
                        ('accel_bias_y', [1.0, 2.0])]


def test_parameter_abuse_is_refused_with_reasons_and_no_sample_is_lost(ros, board):
    driver = start_driver(ros, board)
    node = ros.start(ComplementaryEstimatorNode)
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    tilt = ros.collect(Float64, 'tilt/complementary', BEST_EFFORT)
    clients = {name: AsyncParameterClient(ros.probe, name)
               for name in ('driver', 'complementary_estimator')}
    assert all(c.wait_for_services(timeout_sec=10.0) for c in clients.values())
    wait_matched(driver, 2)
    streamer = Streamer(board, rate=500.0)
    calls = []
    try:
        start = time.monotonic()
        for k in range(600):  # 600 requests in about 2 s, 90 % of them bad
            table = (BAD_DRIVER_VALUES, GOOD_DRIVER_VALUES, BAD_ESTIMATOR_VALUES)[k % 10 % 3]
            name, value = table[k % len(table)]
            target = 'complementary_estimator' if table is BAD_ESTIMATOR_VALUES else 'driver'
            calls.append((table is not GOOD_DRIVER_VALUES, name, value,
                          clients[target].set_parameters([Parameter(name, value=value)])))
            time.sleep(max(0.0, start + 0.0033 * k - time.monotonic()))
        assert wait_for(lambda: all(future.done() for *_, future in calls), 30.0)
    finally:
        streamer.stop()
    for bad, name, value, future in calls:
        result = future.result().results[0]
        assert result.successful != bad, (name, value, result.reason)
        if bad:
            assert result.reason, (name, value)
    assert wait_for(lambda: len(received) >= streamer.written and len(tilt) >= streamer.written), \
        (len(received), len(tilt), streamer.written, driver.parser.counters, node.received)
    assert driver.parser.counters.frames == streamer.written == len(received)
    assert driver.parser.counters.samples_lost == 0 and driver.connected
    assert node.received == streamer.written and node.estimator.skipped.total == 0
    assert driver.get_parameter('baud').value == 250000
    assert node.get_parameter('alpha').value == 0.98
