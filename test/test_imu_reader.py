"""The estimators' Imu reader: the fields it takes from CDR bytes equal rclpy's."""

from minseg_tilt.estimator_node import imu_sample
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Imu


@pytest.mark.parametrize('frame_id', ['', 'imu', 'imu_link', 'a_much_longer_frame_name'])
def test_serialized_imu_reader_matches_rclpy_deserialization(frame_id):
    msg = Imu()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1234, 567_891
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = 0.1, -2.5, 3e-7
    a = msg.linear_acceleration
    a.x, a.y, a.z = -9.81, 1e300, float('nan')
    msg.angular_velocity_covariance[4] = 7.0
    msg.orientation.w = 0.5
    t, gyro, accel = imu_sample(serialize_message(msg))
    assert t == 1234 + 567_891 * 1e-9
    assert gyro == (0.1, -2.5, 3e-7)
    assert accel[:2] == (-9.81, 1e300) and accel[2] != accel[2]


def test_a_message_in_another_encoding_is_deserialized():
    msg = Imu()
    msg.angular_velocity.x = 1.5
    data = bytearray(serialize_message(msg))
    data[1] = 0x03  # not plain CDR: the reader falls back to rclpy, which ignores the header
    assert imu_sample(bytes(data))[1] == (1.5, 0.0, 0.0)
