"""The one-process pipeline: the driver feeds its estimators in-process, same numbers."""

from minseg_tilt.core.estimators import AccelTilt, ComplementaryFilter, GyroIntegrator
from minseg_tilt.core.protocol import encode_frame, RawSample
from minseg_tilt.pipeline import pipeline_nodes
from minseg_tilt.pty_board import PtyBoard
import numpy as np
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import wait_for
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64

BEST_EFFORT = QoSProfile(depth=5000, reliability=ReliabilityPolicy.BEST_EFFORT)


def test_pipeline_estimates_equal_the_batch_core_on_what_the_driver_published(ros, tmp_path):
    with PtyBoard(link=str(tmp_path / 'minseg')) as board:
        nodes = pipeline_nodes(context=ros.context, parameter_overrides=[
            Parameter('port', value=board.link), Parameter('alpha', value=0.9)])
        for node in nodes:
            ros.add(node)
        driver = nodes[0]
        imu = ros.collect(Imu, 'imu/data_raw', BEST_EFFORT)
        outputs = {topic: ros.collect(Float64, f'tilt/{topic}')
                   for topic in ('gyro', 'accel', 'complementary')}
        assert wait_for(lambda: driver.connected)
        assert wait_for(lambda: driver.publisher.get_subscription_count() > 0)
        for k in range(200):
            tilt = -1.5 * k / 200
            board.write(encode_frame(RawSample(
                accel=(0, round(8192 * np.sin(tilt)), round(8192 * np.cos(tilt))),
                gyro=(70 - 3 * k, 1, -2), seq=k, t_us=1_000_000 + 10_000 * k)))
            if k % 20 == 19:
                count = k + 1
                assert wait_for(lambda: len(imu) >= count
                                and all(len(v) >= count for v in outputs.values()))
    t = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in imu])
    gyro = np.array([(m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z)
                     for m in imu])
    accel = np.array([(m.linear_acceleration.x, m.linear_acceleration.y,
                       m.linear_acceleration.z) for m in imu])
    for topic, estimator_class, node in zip(outputs, (GyroIntegrator, AccelTilt,
                                                      ComplementaryFilter), nodes[1:]):
        expected = estimator_class.batch(t, gyro, accel, node.estimator.params)
        np.testing.assert_allclose([m.data for m in outputs[topic]], expected, atol=1e-12)
        assert node.received == 200
