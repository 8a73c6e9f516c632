"""``record`` killed with SIGKILL mid-stream keeps all but the last flush period, byte for byte."""

import os
import pathlib
import random
import re
import resource
import signal
import subprocess
import sys
import time

from minseg_tilt.bag_recovery import recover
import pytest
from rclpy.qos import QoSProfile
from ros_harness import wait_for
from sensor_msgs.msg import Imu

ROOT = pathlib.Path(__file__).resolve().parents[1]
RATE = 1000.0  # Hz, the firmware's fastest stream
FLUSH_PERIOD = 1.0  # s, record's default
KILL_MOMENTS = random.Random(9).sample(range(1100, 3100, 10), 10)  # ms after the first sample
CASES = [('mcap' if k % 2 else 'sqlite3', ms / 1000.0) for k, ms in enumerate(KILL_MOMENTS)]


def imu(k: int) -> Imu:
    msg = Imu()
    msg.header.stamp.sec, msg.header.stamp.nanosec = k // 1000, (k % 1000) * 1_000_000
    msg.header.frame_id = 'imu_link'
    msg.angular_velocity.x = 1e-3 * k
    msg.linear_acceleration.z = 9.81 - 1e-6 * k
    return msg


def publish_until(pub, seconds: float) -> list[float]:
    """Publish imu(0), imu(1), ... at RATE for ``seconds``; return each publish's monotonic s."""
    times = []
    start = time.monotonic()
    while time.monotonic() - start < seconds:
        pub.publish(imu(len(times)))
        times.append(time.monotonic())
        pause = start + len(times) / RATE - time.monotonic()
        if pause > 0:
            time.sleep(pause)
    return times


@pytest.mark.parametrize('storage,kill_after', CASES)
def test_a_killed_recording_keeps_every_message_older_than_the_flush_period(
        ros, tmp_path, storage, kill_after):
    reliable = QoSProfile(depth=10000)
    second: list[bytes] = []  # a subscriber that is stopped cleanly: what was published
    ros.probe.create_subscription(Imu, 'imu/data_raw', second.append, reliable, raw=True)
    pub = ros.publisher(Imu, 'imu/data_raw', reliable)
    bag = tmp_path / 'bag'
    process = subprocess.Popen(
        [sys.executable, '-m', 'minseg_tilt.record', '-o', str(bag), '--storage', storage,
         '--flush-period', str(FLUSH_PERIOD), '--quiet', 'imu/data_raw'],
        cwd=ROOT, env={**os.environ, 'PYTHONPATH': str(ROOT)}, stderr=subprocess.PIPE)
    try:
        assert wait_for(lambda: pub.get_subscription_count() == 2, 20.0), 'record not up'
        times = publish_until(pub, kill_after)
        killed_at = time.monotonic()
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=10.0)
    finally:
        process.kill()
        process.stderr.close()
    assert process.returncode == -signal.SIGKILL
    assert wait_for(lambda: len(second) == len(times)), (len(second), len(times))
    assert not (bag / 'metadata.yaml').exists()
    recovered = [m.data for r in recover(bag) for m in r.messages]
    due = sum(t <= killed_at - FLUSH_PERIOD for t in times)
    assert len(recovered) >= due, f'{len(recovered)} recovered, {due} due of {len(times)}'
    assert recovered == second[:len(recovered)]  # byte-identical, in order, none twice


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_write_error_ends_recording_with_one_line_and_a_readable_bag(ros, tmp_path, storage):
    reliable = QoSProfile(depth=10000)
    second: list[bytes] = []
    ros.probe.create_subscription(Imu, 'imu/data_raw', second.append, reliable, raw=True)
    pub = ros.publisher(Imu, 'imu/data_raw', reliable)
    bag = tmp_path / 'bag'
    limit = 300_000  # bytes: about a second of 1 kHz Imu messages

    def limit_file_size() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    process = subprocess.Popen(
        [sys.executable, '-m', 'minseg_tilt.record', '-o', str(bag), '--storage', storage,
         '--flush-period', '0.2', '--quiet', 'imu/data_raw'],
        cwd=ROOT, env={**os.environ, 'PYTHONPATH': str(ROOT)}, stderr=subprocess.PIPE,
        text=True, preexec_fn=limit_file_size)
    try:
        assert wait_for(lambda: pub.get_subscription_count() == 2, 20.0), 'record not up'
        k = 0
        deadline = time.monotonic() + 30.0
        while process.poll() is None and time.monotonic() < deadline:
            pub.publish(imu(k))
            k += 1
            time.sleep(1.0 / RATE)
        _, stderr = process.communicate(timeout=10.0)
    finally:
        process.kill()
    assert process.returncode == 1, stderr
    (line,) = [text for text in stderr.splitlines() if 'cannot write' in text]
    assert line.startswith(f'record: cannot write {bag}: ')
    kept = int(re.search(r'kept (\d+) messages over [\d.]+ s, readable as they are', line)[1])
    assert 'Traceback' not in stderr
    recovered = [m.data for r in recover(bag) for m in r.messages]
    assert len(recovered) >= kept > 100
    assert wait_for(lambda: len(second) == k)
    assert recovered == second[:len(recovered)]
