"""The estimator nodes over real DDS: outputs, live parameters, params files, reset."""

import math
import pathlib
import subprocess
import sys

from minseg_tilt.accel_estimator import AccelEstimatorNode
from minseg_tilt.complementary_estimator import ComplementaryEstimatorNode
from minseg_tilt.core.estimators import (AccelTilt, ComplementaryFilter, EstimatorParams,
                                         GyroIntegrator)
from minseg_tilt.gyro_estimator import GyroEstimatorNode
import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_harness import wait_for
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

CONFIG = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'minseg_tilt.yaml'
NODES = [
    (GyroEstimatorNode, GyroIntegrator, 'tilt/gyro'),
    (AccelEstimatorNode, AccelTilt, 'tilt/accel'),
    (ComplementaryEstimatorNode, ComplementaryFilter, 'tilt/complementary'),
]


def imu(t: float, gyro, accel) -> Imu:
    msg = Imu()
    msg.header.stamp.sec = int(t)
    msg.header.stamp.nanosec = round((t - int(t)) * 1e9)
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = map(float, gyro)
    a = msg.linear_acceleration
    a.x, a.y, a.z = map(float, accel)
    return msg


def stamp_seconds(msg: Imu) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def sweep(n: int = 60, rate: float = 50.0):
    """Return n Imu messages of a robot tilting from flat towards standing."""
    t = 100.0 + np.arange(n) / rate
    angle = -0.8 * np.sin(np.linspace(0.0, math.pi / 2, n))
    rate_x = np.gradient(angle, t) + 0.01
    messages = [imu(tk, (w, 0.0, 0.0), (0.0, 9.8 * math.sin(th), 9.8 * math.cos(th)))
                for tk, w, th in zip(t, rate_x, angle)]
    return messages


def send(ros, messages, received, expected_count, resend_after=2.0, tries=5):
    """
    Publish messages one at a time, each once its predecessor's estimate is in.

    The sensor stream is best effort (IMU_QOS), the estimates reliable (TILT_QOS): a sample
    whose estimate has not come after resend_after s was lost on the way in, and is sent
    again, up to tries times (a loaded machine drops one now and then; one that did arrive
    late is skipped when sent again, its stamp not advancing).
    """
    pub = ros.publisher(Imu, 'imu/data_raw')
    assert wait_for(lambda: pub.get_subscription_count() > 0)
    for msg in messages:
        count = len(received) + 1
        for _ in range(tries):
            pub.publish(msg)
            if wait_for(lambda: len(received) >= count, resend_after):
                break
        else:
            raise AssertionError(f'no output for a sample in {tries} tries')
    assert len(received) == expected_count


@pytest.mark.parametrize('node_class,estimator_class,topic', NODES)
def test_each_estimator_node_publishes_what_its_core_computes(ros, node_class,
                                                              estimator_class, topic):
    params = EstimatorParams(gyro_bias=0.01, accel_bias_y=0.1, accel_bias_z=-0.2, alpha=0.9)
    overrides = [Parameter(k, value=v) for k, v in vars(params).items()
                 if node_class is ComplementaryEstimatorNode or k != 'alpha']
    if node_class is not ComplementaryEstimatorNode:
        params = EstimatorParams(**{**vars(params), 'alpha': 0.98})
    ros.start(node_class, parameter_overrides=overrides)
    received = ros.collect(Float64, topic)
    messages = sweep()
    send(ros, messages, received, len(messages))
    t = np.array([stamp_seconds(m) for m in messages])
    gyro = np.array([[m.angular_velocity.x, 0, 0] for m in messages])
    accel = np.array([[0, m.linear_acceleration.y, m.linear_acceleration.z] for m in messages])
    expected = estimator_class.batch(t, gyro, accel, params)
    np.testing.assert_allclose([m.data for m in received], expected, atol=1e-12)


def test_gyro_node_integrates_euler_backward_from_zero(ros):
    ros.start(GyroEstimatorNode, parameter_overrides=[Parameter('gyro_bias', value=0.5)])
    received = ros.collect(Float64, 'tilt/gyro')
    # Lab eq. 2.2 by hand: the first rate is never used; then 0.1 s x (rate - 0.5 rad/s).
    messages = [imu(10.0, (9.0, 0, 0), (0, 0, 9.8)), imu(10.1, (1.5, 0, 0), (0, 0, 9.8)),
                imu(10.2, (2.5, 0, 0), (0, 0, 9.8)), imu(10.3, (0.5, 0, 0), (0, 0, 9.8))]
    send(ros, messages, received, 4)
    np.testing.assert_allclose([m.data for m in received], [0.0, 0.1, 0.3, 0.3], atol=1e-9)


def test_accel_node_reads_zero_flat_and_minus_half_pi_standing(ros):
    ros.start(AccelEstimatorNode)
    received = ros.collect(Float64, 'tilt/accel')
    send(ros, [imu(1.0, (0, 0, 0), (0, 0, 9.8)), imu(1.01, (0, 0, 0), (0, -9.8, 0))],
         received, 2)
    np.testing.assert_allclose([m.data for m in received], [0.0, -math.pi / 2], atol=1e-12)


def test_parameter_change_applies_from_the_next_sample_without_reset(ros):
    ros.start(GyroEstimatorNode)
    received = ros.collect(Float64, 'tilt/gyro')
    send(ros, [imu(1.0, (1.0, 0, 0), (0, 0, 9.8)), imu(1.1, (1.0, 0, 0), (0, 0, 9.8))],
         received, 2)
    results = ros.set_parameters('gyro_estimator', [Parameter('gyro_bias', value=1.0)])
    assert results[0].successful
    send(ros, [imu(1.2, (1.0, 0, 0), (0, 0, 9.8)), imu(1.3, (3.0, 0, 0), (0, 0, 9.8))],
         received, 4)
    np.testing.assert_allclose([m.data for m in received], [0.0, 0.1, 0.1, 0.3], atol=1e-9)


@pytest.mark.parametrize('name,value,words', [
    ('alpha', 1.5, ['alpha', 'Min: 0.0', 'Max: 1.0']),
    ('alpha', float('nan'), ['alpha', 'nan']),
    ('alpha', -0.1, ['alpha', 'Min: 0.0']),
    ('alpha', 1, ['type']),
    ('alpha', 'high', ['type']),
    ('sample_time', -0.04, ['sample_time']),
    ('gyro_bias', float('inf'), ['gyro_bias']),
    ('max_gap', 0.0, ['max_gap']),
])
def test_invalid_parameter_is_refused_with_reason_and_old_value_stays(ros, name, value, words):
    ros.start(ComplementaryEstimatorNode)
    before = ros.get_parameters('complementary_estimator', [name])
    result = ros.set_parameters('complementary_estimator', [Parameter(name, value=value)])[0]
    assert not result.successful
    for word in words:
        assert word.lower() in result.reason.lower()
    assert ros.get_parameters('complementary_estimator', [name]) == before


def test_valid_parameter_set_through_the_service_reaches_the_estimator(ros):
    node = ros.start(ComplementaryEstimatorNode)
    result = ros.set_parameters('complementary_estimator', [Parameter('alpha', value=0.5)])[0]
    assert result.successful
    assert wait_for(lambda: node.estimator.params.alpha == 0.5)


def test_params_file_sets_the_lab_values(ros):
    node = ros.start(ComplementaryEstimatorNode,
                     cli_args=['--ros-args', '--params-file', str(CONFIG)])
    assert node.estimator.params.alpha == 0.9
    assert node.estimator.params.gyro_bias == pytest.approx(70 / 131.072 * math.pi / 180)


@pytest.mark.parametrize('body,words', [
    ('alpha: 1.7', ['alpha', '1.7']),
    ('alpha: 1', ['alpha', 'type']),
    ('gyro_bias: .nan', ['gyro_bias']),
])
def test_bad_params_file_fails_the_start_with_the_reason(tmp_path, body, words):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    ' + body + '\n')
    run = subprocess.run(
        [sys.executable, '-m', 'minseg_tilt.complementary_estimator',
         '--ros-args', '--params-file', str(bad)],
        capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert 'Traceback' not in run.stderr
    for word in words:
        assert word.lower() in run.stderr.lower()


@pytest.mark.parametrize('executable', ['complementary_estimator', 'calibrate', 'record'])
@pytest.mark.parametrize('problem', ['missing', 'not yaml'])
def test_a_params_file_rcl_cannot_read_fails_the_start_in_one_line(
        tmp_path, executable, problem):
    params = tmp_path / 'params.yaml'
    if problem == 'not yaml':
        params.write_text('/**:\n  ros__parameters: [1\n')
    run = subprocess.run(
        [sys.executable, '-m', f'minseg_tilt.{executable}', '--ros-args', '--params-file',
         str(params)], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert run.returncode == 2, run.stderr
    assert 'Traceback' not in run.stderr
    program = 'minseg_tilt' if executable.endswith('_estimator') else executable
    assert f'{program}: cannot start: ' in run.stderr
    assert "Couldn't parse params file" in run.stderr
    assert '.c:' not in run.stderr.split('cannot start:')[1]   # no C source locations
    assert [p.name for p in tmp_path.iterdir()] == (['params.yaml'] if params.exists() else [])


def test_reset_service_restarts_the_estimate(ros):
    ros.start(GyroEstimatorNode)
    received = ros.collect(Float64, 'tilt/gyro')
    send(ros, [imu(1.0, (1.0, 0, 0), (0, 0, 9.8)), imu(1.1, (1.0, 0, 0), (0, 0, 9.8))],
         received, 2)
    response = ros.call(Trigger, 'gyro_estimator/reset', Trigger.Request())
    assert response.success
    send(ros, [imu(1.2, (1.0, 0, 0), (0, 0, 9.8)), imu(1.3, (1.0, 0, 0), (0, 0, 9.8))],
         received, 4)
    np.testing.assert_allclose([m.data for m in received], [0.0, 0.1, 0.0, 0.1], atol=1e-9)


def test_stray_samples_are_skipped_and_never_published_as_nonfinite(ros):
    node = ros.start(ComplementaryEstimatorNode)
    received = ros.collect(Float64, 'tilt/complementary')
    good = [imu(5.0 + k * 0.01, (0, 0, 0), (0, 0, 9.8)) for k in range(3)]
    send(ros, good, received, 3)
    pub = ros.publisher(Imu, 'imu/data_raw')
    for bad in [imu(5.03, (math.nan, 0, 0), (0, 0, 9.8)), imu(5.03, (0, 0, 0), (0, 0, 0)),
                imu(5.03, (0, 0, 0), (0, math.inf, 9.8)), imu(1.0, (0, 0, 0), (0, 0, 9.8)),
                imu(9000.0, (0, 0, 0), (0, 0, 9.8))]:
        pub.publish(bad)
    assert wait_for(lambda: node.estimator.skipped.total == 5)
    send(ros, [imu(5.04, (0, 0, 0), (0, -9.8, 0))], received, 4)
    assert all(math.isfinite(m.data) for m in received)
    assert received[-1].data == pytest.approx(0.02 * -math.pi / 2)


def test_complementary_options_switched_on_live_reach_the_filter(ros):
    node = ros.start(ComplementaryEstimatorNode)
    received = ros.collect(Float64, 'tilt/complementary')
    options = [Parameter('time_constant', value=0.5), Parameter('accel_gating', value=True),
               Parameter('saturation', value=True), Parameter('gating_acceleration', value=2.0)]
    assert all(r.successful for r in ros.set_parameters('complementary_estimator', options))
    messages = sweep()
    send(ros, messages, received, len(messages))
    t = np.array([stamp_seconds(m) for m in messages])
    gyro = np.array([[m.angular_velocity.x, 0, 0] for m in messages])
    accel = np.array([[0, m.linear_acceleration.y, m.linear_acceleration.z] for m in messages])
    params = EstimatorParams(time_constant=0.5, accel_gating=True, saturation=True,
                             gating_acceleration=2.0)
    assert node.estimator.params == params
    np.testing.assert_allclose([m.data for m in received],
                               ComplementaryFilter.batch(t, gyro, accel, params), atol=1e-12)


@pytest.mark.parametrize('value,words', [
    (1, ['alpha', 'double', '[0.0, 1.0]', 'integer', 'write 1.0']),
    ('high', ['alpha', 'double', '[0.0, 1.0]', 'string']),
    (True, ['alpha', 'double', 'bool']),
])
def test_wrong_type_is_refused_with_a_reason_naming_the_parameter_and_range(ros, value, words):
    node = ros.start(ComplementaryEstimatorNode)
    result = ros.set_parameters('complementary_estimator', [Parameter('alpha', value=value)])[0]
    assert not result.successful
    for word in words:
        assert word in result.reason
    assert node.get_parameter('alpha').type_ == Parameter.Type.DOUBLE
    assert node.estimator.params.alpha == 0.98
