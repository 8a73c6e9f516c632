"""The Kalman and complementary nodes replay a real recording exactly as the batch core does."""

from pathlib import Path

from minseg_tilt.complementary_estimator import ComplementaryEstimatorNode
from minseg_tilt.core.estimators import ComplementaryFilter, EstimatorParams
from minseg_tilt.core.kalman import KalmanParams, TiltKalman
from minseg_tilt.core.recordings import find_recordings, load_recording
from minseg_tilt.kalman_estimator import KalmanEstimatorNode
import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_harness import wait_for
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

DATA = Path(__file__).resolve().parents[2] / 'shared' / 'data'
SAMPLES = 300


def imu_message(t_ns: int, gyro, accel) -> Imu:
    msg = Imu()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(t_ns), 1_000_000_000)
    w, a = msg.angular_velocity, msg.linear_acceleration
    w.x, w.y, w.z = map(float, gyro)
    a.x, a.y, a.z = map(float, accel)
    return msg


def replay(ros, messages, lists, subscribers=2):
    pub = ros.publisher(Imu, 'imu/data_raw')
    assert wait_for(lambda: pub.get_subscription_count() >= subscribers)
    for k, msg in enumerate(messages):
        pub.publish(msg)
        # one at a time, so the best-effort stream cannot drop a sample under load
        assert wait_for(lambda: all(len(x) > k for x in lists)), f'no output for sample {k}'


def test_replayed_recording_gives_the_batch_angles_on_both_nodes(ros):
    paths = find_recordings(DATA)
    if not paths:
        pytest.skip('no shared recordings on this machine')
    rec = load_recording(next(p for p in paths if 'song' in str(p)))
    t_ns = np.round((rec.t[:SAMPLES] + 100.0) * 1e9).astype(np.int64)
    gyro, accel = rec.gyro[:SAMPLES], rec.accel[:SAMPLES]
    params = KalmanParams(gyro_bias=0.01, gyro_full_scale=0.0)
    ros.start(KalmanEstimatorNode, parameter_overrides=[
        Parameter('gyro_bias', value=0.01), Parameter('gyro_full_scale', value=0.0)])
    ros.start(ComplementaryEstimatorNode)
    kalman = ros.collect(Float64, 'tilt/kalman')
    bias = ros.collect(Float64, 'tilt/kalman/gyro_bias')
    complementary = ros.collect(Float64, 'tilt/complementary')
    replay(ros, [imu_message(*x) for x in zip(t_ns, gyro, accel)], [kalman, complementary, bias])
    t = (t_ns // 1_000_000_000) + (t_ns % 1_000_000_000) * 1e-9
    angle, learned = TiltKalman.batch_states(t, gyro, accel, params)
    np.testing.assert_allclose([m.data for m in kalman], angle, rtol=0, atol=1e-12)
    np.testing.assert_allclose([m.data for m in bias], learned[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose([m.data for m in complementary],
                               ComplementaryFilter.batch(t, gyro, accel, EstimatorParams()),
                               rtol=0, atol=1e-12)


def test_kalman_node_parameters_are_live_ranged_and_reset_restarts(ros):
    node = ros.start(KalmanEstimatorNode)
    ok = ros.set_parameters('kalman_estimator', [Parameter('gyro_bias_walk', value=1e-3)])[0]
    assert ok.successful
    assert wait_for(lambda: node.estimator.params.gyro_bias_walk == 1e-3)
    bad = ros.set_parameters('kalman_estimator', [Parameter('accel_noise_density', value=0.0)])
    assert not bad[0].successful and 'accel_noise_density' in bad[0].reason
    received = ros.collect(Float64, 'tilt/kalman')
    replay(ros, [imu_message(10**9 + k * 10**7, (0.05, 0.0, 0.0), (0.0, -9.8, 0.0))
                 for k in range(20)], [received], subscribers=1)
    assert node.estimator.gyro_bias[0] != 0.0
    assert ros.call(Trigger, 'kalman_estimator/reset', Trigger.Request()).success
    assert wait_for(lambda: node.estimator.gyro_bias == (0.0, 0.0, 0.0))


@pytest.mark.parametrize('name, default, refused, taken', [
    ('drift_noise_factor', 10.0, 0.5, 1.0),   # a factor below one; 1 turns the check off
    ('accel_gain_error', 0.03, 0.5, 0.0),     # past 30 %; 0 stops learning the gains
])
def test_a_tuning_past_its_range_is_refused_and_one_within_it_is_taken_live(
        ros, name, default, refused, taken):
    node = ros.start(KalmanEstimatorNode)
    assert getattr(node.estimator.params, name) == default
    bad = ros.set_parameters('kalman_estimator', [Parameter(name, value=refused)])
    assert not bad[0].successful and name in bad[0].reason
    assert getattr(node.estimator.params, name) == default
    ok = ros.set_parameters('kalman_estimator', [Parameter(name, value=taken)])
    assert ok[0].successful
    assert wait_for(lambda: getattr(node.estimator.params, name) == taken)


WITHOUT_NUMBA = """
import sys
sys.modules['numba'] = None          # as if numba were not installed
import rclpy
from minseg_tilt.kalman_estimator import KalmanEstimatorNode
rclpy.init()
node = KalmanEstimatorNode()
print(node.estimator.update(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 9.8)))
node.destroy_node()
rclpy.try_shutdown()
"""


def test_without_numba_the_node_still_runs_and_says_it_is_slower_in_one_line():
    import subprocess
    import sys
    done = subprocess.run([sys.executable, '-c', WITHOUT_NUMBA], capture_output=True,
                          text=True, timeout=60, cwd=Path(__file__).parents[1])
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == '0.0'
    warnings = [line for line in done.stderr.splitlines() if 'numba' in line]
    assert len(warnings) == 1 and 'plain Python' in warnings[0]
