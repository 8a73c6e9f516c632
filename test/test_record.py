"""``record``: real rosbag2 files that rosbags reads back message for message, clean stops."""

import inspect
import os
import pathlib
import signal
import subprocess
import sys
import threading

from live_session import RATE, record_live_session, SECONDS
from minseg_tilt import analyze, record
from minseg_tilt.record import BagWriteError, BagWriter, parse_arguments, RecordNode
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from ros_harness import wait_for
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosReliability
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import get_typestore, Stores
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64

ROOT = pathlib.Path(__file__).resolve().parents[1]
RELIABLE = QoSProfile(depth=100)
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def read_bag(path: pathlib.Path) -> dict[str, list]:
    """Return the deserialized messages of a bag by topic, in order, with their connections."""
    by_topic: dict[str, list] = {}
    with AnyReader([path], default_typestore=TYPESTORE) as reader:
        for connection, _, raw in reader.messages():
            by_topic.setdefault(connection.topic, []).append(
                reader.deserialize(raw, connection.msgtype))
        by_topic['connections'] = {c.topic: c for c in reader.connections}
    return by_topic


def imu(k: int) -> Imu:
    msg = Imu()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + k, 1000 * k
    msg.header.frame_id = 'imu_link'
    msg.angular_velocity.x = 0.01 * k
    msg.linear_acceleration.z = 9.8 - 0.001 * k
    return msg


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_record_writes_every_message_with_type_hash_and_qos(ros, tmp_path, storage):
    imu_pub = ros.publisher(Imu, 'imu/data_raw', RELIABLE)
    tilt_pub = ros.publisher(Float64, 'tilt/gyro',
                             QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    bag = BagWriter(tmp_path / 'bag', storage)
    recorder = ros.start(RecordNode, bag=bag, topics=['imu/data_raw', 'tilt/gyro', 'tilt/none'])
    assert wait_for(lambda: recorder.pending == ['/tilt/none'])
    assert wait_for(lambda: imu_pub.get_subscription_count() == 1
                    and tilt_pub.get_subscription_count() == 1)
    for k in range(50):
        imu_pub.publish(imu(k))
        tilt_pub.publish(Float64(data=0.5 * k))
        assert wait_for(lambda: bag.counts['/tilt/gyro'] == k + 1
                        and bag.counts['/imu/data_raw'] == k + 1)
    bag.close()
    read = read_bag(tmp_path / 'bag')
    assert [(m.header.stamp.sec, m.header.stamp.nanosec, m.angular_velocity.x,
             m.linear_acceleration.z, m.header.frame_id) for m in read['/imu/data_raw']] == [
        (100 + k, 1000 * k, 0.01 * k, 9.8 - 0.001 * k, 'imu_link') for k in range(50)]
    assert [m.data for m in read['/tilt/gyro']] == [0.5 * k for k in range(50)]
    connections = read['connections']
    assert set(connections) == {'/imu/data_raw', '/tilt/gyro'}
    assert connections['/imu/data_raw'].msgtype == 'sensor_msgs/msg/Imu'
    assert connections['/imu/data_raw'].digest == TYPESTORE.hash_rihs01('sensor_msgs/msg/Imu')
    assert connections['/tilt/gyro'].digest == TYPESTORE.hash_rihs01('std_msgs/msg/Float64')
    offered = connections['/tilt/gyro'].ext.offered_qos_profiles
    assert [q.reliability for q in offered] == [QosReliability.BEST_EFFORT]
    assert (tmp_path / 'bag' / 'metadata.yaml').exists()


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_live_session_is_recorded_message_for_message(ros, tmp_path, storage):
    imu_seen = ros.collect(Imu, 'imu/data_raw', QoSProfile(
        depth=5000, reliability=ReliabilityPolicy.BEST_EFFORT))
    counts = record_live_session(ros, tmp_path / 'bag', storage)
    read = read_bag(tmp_path / 'bag')
    assert {topic: len(messages) for topic, messages in read.items()
            if topic != 'connections'} == counts
    assert counts['/imu/data_raw'] == len(imu_seen) > 0.9 * RATE * SECONDS
    assert [m.angular_velocity.x for m in read['/imu/data_raw']] == [
        m.angular_velocity.x for m in imu_seen]
    assert counts['/tilt/truth'] > 0.9 * RATE * SECONDS


@pytest.mark.parametrize('signum,storage', [(signal.SIGINT, 'mcap'),
                                            (signal.SIGTERM, 'sqlite3')])
def test_record_closes_the_bag_cleanly_on_a_signal(ros, tmp_path, signum, storage):
    pub = ros.publisher(Float64, 'tilt/gyro', RELIABLE)
    process = subprocess.Popen(
        [sys.executable, '-m', 'minseg_tilt.record', '-o', str(tmp_path / 'bag'),
         '--storage', storage, 'tilt/gyro'],
        cwd=ROOT, env={**os.environ, 'PYTHONPATH': str(ROOT)}, stderr=subprocess.PIPE,
        text=True)
    try:
        assert wait_for(lambda: pub.get_subscription_count() == 1, 15.0), 'record not up'
        for k in range(20):
            pub.publish(Float64(data=float(k)))
        wait_for(lambda: False, 0.5)
        process.send_signal(signum)
        _, stderr = process.communicate(timeout=10.0)
    finally:
        process.kill()
    assert process.returncode == 0, stderr
    assert 'closed' in stderr and 'Traceback' not in stderr
    assert [m.data for m in read_bag(tmp_path / 'bag')['/tilt/gyro']] == [
        float(k) for k in range(20)]


def test_record_refuses_an_existing_folder(tmp_path):
    result = subprocess.run(
        [sys.executable, '-m', 'minseg_tilt.record', '-o', str(tmp_path)], cwd=ROOT,
        capture_output=True, text=True, timeout=30.0)
    assert result.returncode == 2
    assert 'exists already' in result.stderr


def test_serialized_bag_messages_deserialize_with_rclpy_too(ros, tmp_path):
    pub = ros.publisher(Float64, 'tilt/accel', RELIABLE)
    bag = BagWriter(tmp_path / 'bag')
    ros.start(RecordNode, bag=bag, topics=['tilt/accel'])
    assert wait_for(lambda: pub.get_subscription_count() == 1)
    pub.publish(Float64(data=-1.25))
    assert wait_for(lambda: bag.counts['/tilt/accel'] == 1)
    bag.close()
    with AnyReader([tmp_path / 'bag']) as reader:
        raw = [data for _, _, data in reader.messages()]
    assert deserialize_message(raw[0], Float64).data == -1.25


class SteppingClock:
    """A stand-in for the ``time`` module whose monotonic clock advances ``step`` s a read."""

    def __init__(self, step: float, fail_at: int = 0) -> None:
        self.now, self.step, self.fail_at, self.reads = 0.0, step, fail_at, 0
        self._lock = threading.Lock()

    def monotonic(self) -> float:
        with self._lock:
            self.reads += 1
            if self.reads == self.fail_at:
                raise RuntimeError('the clock failed')
            self.now += self.step
            return self.now


def test_a_flush_deadline_passing_between_two_clock_reads_still_closes_the_bag(
        tmp_path, monkeypatch):
    # read 1: the write came at 0.3 s, its flush is due at 0.8 s; the writer thread reads
    # 0.6 s (due in 0.2 s), then 0.9 s: a second read would make the wait negative
    monkeypatch.setattr(record, 'time', SteppingClock(0.3))
    bag = BagWriter(tmp_path / 'bag', flush_period=1.0)
    bag.add_topic('/tilt/gyro', 'std_msgs/msg/Float64')
    bag.write('/tilt/gyro', 1, serialize_message(Float64(data=2.5)))
    bag.close()
    assert bag.error is None and (tmp_path / 'bag' / 'metadata.yaml').is_file()
    assert [m.data for m in read_bag(tmp_path / 'bag')['/tilt/gyro']] == [2.5]


def test_any_failure_of_the_writer_thread_is_raised_by_close(tmp_path, monkeypatch):
    monkeypatch.setattr(record, 'time', SteppingClock(0.3, fail_at=2))
    bag = BagWriter(tmp_path / 'bag', flush_period=1.0)
    bag.add_topic('/tilt/gyro', 'std_msgs/msg/Float64')
    bag.write('/tilt/gyro', 1, b'')
    with pytest.raises(BagWriteError, match='RuntimeError: the clock failed'):
        bag.close()


def test_a_rosbags_without_what_the_flush_relies_on_is_refused_when_the_bag_opens(
        tmp_path, monkeypatch):
    monkeypatch.delattr(McapWriter, 'close_chunk')
    with pytest.raises(BagWriteError, match=r'rosbags [\d.]+ storage writer has no close_chunk'):
        BagWriter(tmp_path / 'bag', 'mcap')


@pytest.mark.parametrize('duration', ['-1', 'nan', 'inf'])
def test_record_refuses_a_duration_that_would_never_or_at_once_stop(capsys, duration):
    with pytest.raises(SystemExit) as stop:
        parse_arguments(['--duration', duration])
    assert stop.value.code == 2
    assert f'--duration must be 0 (until Ctrl-C) or more seconds, not {float(duration)}' in (
        capsys.readouterr().err)


@pytest.mark.parametrize('module', [record, analyze])
def test_every_public_function_of_record_and_analyze_has_type_hints(module):
    functions = [f for name, f in vars(module).items() if inspect.isfunction(f)
                 and not name.startswith('_') and f.__module__ == module.__name__]
    functions += [m for c in vars(module).values() if inspect.isclass(c)
                  and c.__module__ == module.__name__ for name, m in vars(c).items()
                  if inspect.isfunction(m) and (name == '__init__' or not name.startswith('_'))]
    for function in functions:
        signature = inspect.signature(function)
        unannotated = [p.name for p in signature.parameters.values()
                       if p.annotation is p.empty and p.name != 'self'
                       and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
        assert not unannotated, f'{function.__qualname__}: {unannotated}'
        assert signature.return_annotation is not signature.empty, function.__qualname__
