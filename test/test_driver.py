"""The driver on a real pseudo-terminal: SI values, formats, remap, unplug, live parameters."""

import math
import time

from minseg_tilt.core.protocol import encode_frame, format_csv, format_i2cdevlib, RawSample
from minseg_tilt.core.scaling import STANDARD_GRAVITY
from minseg_tilt.driver import DriverNode
from minseg_tilt.pty_board import PtyBoard
from minseg_tilt.sim import SimNode
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import wait_for
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64

BEST_EFFORT = QoSProfile(depth=5000, reliability=ReliabilityPolicy.BEST_EFFORT)
RAD_S_PER_COUNT = math.radians(250.0) / 32768
M_S2_PER_COUNT = 4 * STANDARD_GRAVITY / 32768
FORMATS = {'binary': encode_frame, 'csv': format_csv, 'i2cdevlib': format_i2cdevlib}


def samples(n: int, start_seq: int = 0, start_us: int = 5_000_000):
    return [RawSample(accel=(10 * k - 300, -8192 + 7 * k, 55 - k), gyro=(70 + k, -3 * k, 2 * k),
                      temp=-1600, seq=(start_seq + k) % 65536,
                      t_us=(start_us + 10_000 * k) % 2 ** 32)
            for k in range(n)]


@pytest.fixture
def board(tmp_path):
    with PtyBoard(link=str(tmp_path / 'minseg')) as pty:
        yield pty


def start_driver(ros, board, **parameters):
    values = {'port': board.link, 'reconnect_period': 0.1, **parameters}
    node = ros.start(DriverNode, parameter_overrides=[Parameter(k, value=v)
                                                      for k, v in values.items()])
    assert wait_for(lambda: node.connected), 'driver did not open the pseudo-terminal'
    return node


def stream(board, encoded: list[bytes], received: list, expected: int, timeout=10.0):
    for k in range(0, len(encoded), 10):
        board.write(b''.join(encoded[k:k + 10]))
        time.sleep(0.005)
    assert wait_for(lambda: len(received) >= expected, timeout), \
        f'{len(received)} of {expected} messages'


def vectors(msg: Imu):
    w, a = msg.angular_velocity, msg.linear_acceleration
    return (w.x, w.y, w.z), (a.x, a.y, a.z)


@pytest.mark.parametrize('protocol', ['binary', 'csv', 'i2cdevlib', 'auto'])
def test_driver_publishes_rep145_si_values_for_every_format(ros, board, protocol):
    fmt = 'binary' if protocol == 'auto' else protocol
    driver = start_driver(ros, board, protocol=protocol, angular_velocity_stddev=0.002,
                          linear_acceleration_stddev=0.05)
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    sent = samples(40)
    stream(board, [FORMATS[fmt](s) for s in sent], received, len(sent))
    for sample, msg in zip(sent, received):
        gyro, accel = vectors(msg)
        np.testing.assert_allclose(gyro, np.array(sample.gyro) * RAD_S_PER_COUNT, rtol=1e-12)
        np.testing.assert_allclose(accel, np.array(sample.accel) * M_S2_PER_COUNT, rtol=1e-12)
        assert msg.header.frame_id == 'imu_link'
        assert msg.orientation_covariance[0] == -1.0
        assert msg.angular_velocity_covariance[0] == pytest.approx(0.002 ** 2)
        assert msg.angular_velocity_covariance[8] == pytest.approx(0.002 ** 2)
        assert msg.linear_acceleration_covariance[4] == pytest.approx(0.05 ** 2)
    assert driver.parser.counters.frames == len(sent)


def test_device_clock_gives_the_device_sample_spacing_not_the_arrival_jitter(ros, board):
    start_driver(ros, board, protocol='binary')
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    rng = np.random.default_rng(5)
    start = time.monotonic()
    for k, sample in enumerate(samples(100)):  # 100 Hz, written up to 4 ms late
        time.sleep(max(0.0, start + 0.01 * k + rng.uniform(0, 0.004) - time.monotonic()))
        board.write(encode_frame(sample))
    assert wait_for(lambda: len(received) >= 100)
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in received])
    spacing = np.diff(stamps)[20:]
    assert np.all(spacing > 0)
    assert np.median(np.abs(spacing - 0.010)) < 2e-4
    assert stamps[-1] <= time.time() + 1e-3


def test_axis_remap_turns_a_rotated_board_into_the_body_frame(ros, board):
    start_driver(ros, board, protocol='binary', axis_remap='-y x z')
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    sent = samples(5)
    stream(board, [encode_frame(s) for s in sent], received, 5)
    for sample, msg in zip(sent, received):
        gyro, accel = vectors(msg)
        ax, ay, az = np.array(sample.accel) * M_S2_PER_COUNT
        np.testing.assert_allclose(accel, (-ay, ax, az), rtol=1e-12)
        gx, gy, gz = np.array(sample.gyro) * RAD_S_PER_COUNT
        np.testing.assert_allclose(gyro, (-gy, gx, gz), rtol=1e-12)


def test_a_saturated_gyro_axis_is_marked_by_its_variance_in_the_message(ros, board):
    start_driver(ros, board, protocol='binary', axis_remap='-y x z',
                 angular_velocity_stddev=0.002)
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    sent = samples(4)
    sent[1] = RawSample(accel=(0, 0, 8192), gyro=(100, 32767, 5), seq=1, t_us=5_010_000)
    sent[2] = RawSample(accel=(0, 0, 8192), gyro=(-32768, 0, -32768), seq=2, t_us=5_020_000)
    stream(board, [encode_frame(s) for s in sent], received, 4)
    clipped, normal = math.radians(250.0) ** 2, 0.002 ** 2
    # body x is −sensor y, body y is sensor x: the variance follows the axis it is read from
    expected = [(normal,) * 3, (clipped, normal, normal), (normal, clipped, clipped),
                (normal,) * 3]
    for msg, variances in zip(received, expected):
        assert tuple(msg.angular_velocity_covariance[[0, 4, 8]]) == pytest.approx(variances)
        assert msg.angular_velocity_covariance[1] == 0.0


def test_cable_pulled_and_replugged_resumes_the_stream(ros, board):
    driver = start_driver(ros, board, protocol='binary')
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    stream(board, [encode_frame(s) for s in samples(20)], received, 20)
    board.unplug()
    assert wait_for(lambda: not driver.connected), 'driver did not notice the unplug'
    assert 'lost' in driver.last_error or 'cannot open' in driver.last_error
    board.replug()
    assert wait_for(lambda: driver.connected, 5.0), 'driver did not reconnect'
    stream(board, [encode_frame(s) for s in samples(20, start_seq=20, start_us=9_000_000)],
           received, 40)
    stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in received]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))


def test_missing_port_is_retried_until_the_board_appears(ros, tmp_path):
    link = str(tmp_path / 'later')
    driver = ros.start(DriverNode, parameter_overrides=[
        Parameter('port', value=link), Parameter('reconnect_period', value=0.1)])
    assert wait_for(lambda: 'cannot open' in driver.last_error)
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    with PtyBoard(link=link) as board:
        assert wait_for(lambda: driver.connected, 5.0)
        stream(board, [encode_frame(s) for s in samples(10)], received, 10)


def test_parameter_service_answers_while_data_flows(ros, board):
    driver = start_driver(ros, board, protocol='binary')
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    sent = samples(300)
    encoded = [encode_frame(s) for s in sent]
    for k in range(0, 300, 30):
        result = ros.set_parameters('driver', [Parameter('frame_id', value=f'imu_{k}')])[0]
        assert result.successful
        board.write(b''.join(encoded[k:k + 30]))
    assert wait_for(lambda: len(received) >= 300)
    assert driver.parser.counters.frames == 300
    assert received[-1].header.frame_id == 'imu_270'


@pytest.mark.parametrize('name,value,words', [
    ('protocol', 'nmea', ['protocol', 'binary']),
    ('axis_remap', 'y x z', ['mirror']),
    ('axis_remap', 'x x z', ['each of x, y, z']),
    ('gyro_full_scale_dps', 300, ['gyro_full_scale_dps', '250']),
    ('accel_full_scale_g', 3, ['accel_full_scale_g']),
    ('baud', 0, ['baud']),
    ('nominal_rate', 50.0, ['read-only']),
])
def test_invalid_driver_parameter_is_refused_and_streaming_goes_on(
        ros, board, name, value, words):
    start_driver(ros, board, protocol='binary')
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    before = ros.get_parameters('driver', [name])
    result = ros.set_parameters('driver', [Parameter(name, value=value)])[0]
    assert not result.successful
    for word in words:
        assert word.lower() in result.reason.lower()
    assert ros.get_parameters('driver', [name]) == before
    stream(board, [encode_frame(s) for s in samples(10)], received, 10)


def test_changing_the_protocol_live_reopens_and_decodes_the_new_format(ros, board):
    driver = start_driver(ros, board, protocol='binary')
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    stream(board, [encode_frame(s) for s in samples(5)], received, 5)
    assert ros.set_parameters('driver', [Parameter('protocol', value='csv')])[0].successful
    assert wait_for(lambda: driver.protocol == 'csv' and driver.connected)
    stream(board, [format_csv(s) for s in samples(5)], received, 10)


def test_driver_reads_the_simulated_minseg_end_to_end(ros, tmp_path):
    link = str(tmp_path / 'sim')
    ros.start(SimNode, parameter_overrides=[Parameter('link', value=link),
                                            Parameter('rate', value=100.0)])
    truth = ros.collect(Float64, 'tilt/truth')
    received = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
    ros.start(DriverNode, parameter_overrides=[Parameter('port', value=link)])
    assert wait_for(lambda: len(received) >= 100, 15.0)
    assert truth
    # Lying flat at the start of the lab session: a_z ≈ 1 g, the gyro x bias 70 counts.
    accel_z = np.mean([m.linear_acceleration.z for m in received])
    gyro_x = np.mean([m.angular_velocity.x for m in received])
    assert accel_z == pytest.approx(STANDARD_GRAVITY, abs=0.3)
    assert gyro_x == pytest.approx(70 * RAD_S_PER_COUNT, abs=2e-3)
