"""/diagnostics from the driver and the estimators: levels, fields and words."""

import os
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from minseg_tilt.complementary_estimator import ComplementaryEstimatorNode
from minseg_tilt.core.protocol import encode_frame, RawSample
from minseg_tilt.diagnostics import Finding, summarize, WARN
from minseg_tilt.driver import DriverNode
from minseg_tilt.pty_board import PtyBoard
import pytest
from rclpy.parameter import Parameter
from ros_harness import wait_for
from sensor_msgs.msg import Imu

DRIVER_FIELDS = {'port', 'baud', 'connected', 'protocol', 'detected', 'rate', 'nominal_rate',
                 'frames', 'crc_failures', 'bad_version', 'skipped_bytes', 'skipped_lines',
                 'seq_gaps', 'samples_lost', 'saturated', 'device_resets', 'last_error'}


def frame(k: int, gyro=(10, 0, 0)) -> bytes:
    return encode_frame(RawSample((0, 0, 8192), gyro, 0, k % 65536, 1_000_000 + 10_000 * k))


@pytest.fixture
def board(tmp_path):
    with PtyBoard(link=str(tmp_path / 'minseg')) as pty:
        yield pty


class Streamer:
    """Write bytes made by ``make(k)`` into a board at 100 Hz on a thread, until stopped."""

    def __init__(self, board: PtyBoard, make) -> None:
        self.make = make
        self._board = board
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        k = 0
        while not self._stop.wait(0.01):
            self._board.write(self.make(k))
            k += 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def statuses(received: list, name: str) -> list[DiagnosticStatus]:
    return [s for array in list(received) for s in array.status if s.name.startswith(name)]


def wait_status(received: list, name: str, predicate, timeout=10.0) -> DiagnosticStatus:
    found = []

    def seen() -> bool:
        found[:] = [s for s in statuses(received, name) if predicate(s)]
        return bool(found)
    assert wait_for(seen, timeout), [(s.level, s.message) for s in statuses(received, name)]
    return found[-1]


def values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def start_driver(ros, board, **parameters):
    values_ = {'port': board.link, 'reconnect_period': 0.1, 'protocol': 'binary',
               'no_frame_timeout': 1.0, **parameters}
    return ros.start(DriverNode, parameter_overrides=[Parameter(k, value=v)
                                                      for k, v in values_.items()])


def test_worst_finding_sets_the_level_and_every_warning_is_said():
    level, message = summarize([Finding(0, 'fine'), Finding(1, 'a'), Finding(1, 'b')], 'ok')
    assert level == WARN and message == 'a; b'
    assert summarize([Finding(0, 'fine')], 'all good') == (0, 'all good')


def test_streaming_driver_reports_ok_with_every_field(ros, board):
    received = ros.collect(DiagnosticArray, '/diagnostics')
    start_driver(ros, board)
    streamer = Streamer(board, frame)
    try:
        status = wait_status(received, 'driver', lambda s: s.level == DiagnosticStatus.OK
                             and int(values(s)['frames']) > 0)
    finally:
        streamer.stop()
    report = values(status)
    assert DRIVER_FIELDS <= set(report)
    assert report['connected'] == 'true' and report['detected'] == 'binary'
    assert report['port'] == board.link and status.hardware_id == board.link
    assert 50.0 < float(report['rate']) < 150.0
    assert 'streaming' in status.message


def test_missing_port_is_an_error_that_says_why(ros, tmp_path):
    received = ros.collect(DiagnosticArray, '/diagnostics')
    ros.start(DriverNode, parameter_overrides=[
        Parameter('port', value=str(tmp_path / 'absent')),
        Parameter('reconnect_period', value=0.1)])
    status = wait_status(received, 'driver', lambda s: s.level == DiagnosticStatus.ERROR)
    assert 'not connected' in status.message and 'cannot open' in status.message
    assert values(status)['connected'] == 'false'


def test_bytes_without_a_valid_frame_warn_in_words(ros, board):
    received = ros.collect(DiagnosticArray, '/diagnostics')
    start_driver(ros, board)
    streamer = Streamer(board, lambda k: os.urandom(25).replace(b'\xa5', b'\x00'))
    try:
        status = wait_status(received, 'driver', lambda s: s.level == DiagnosticStatus.WARN
                             and 'no valid frame' in s.message)
    finally:
        streamer.stop()
    assert 'baud' in status.message and 'protocol' in status.message


def test_silent_board_warns_that_no_bytes_arrive(ros, board):
    received = ros.collect(DiagnosticArray, '/diagnostics')
    start_driver(ros, board)
    status = wait_status(received, 'driver', lambda s: s.level == DiagnosticStatus.WARN)
    assert 'no bytes' in status.message


def test_lost_samples_saturation_and_rate_mismatch_warn(ros, board):
    received = ros.collect(DiagnosticArray, '/diagnostics')
    start_driver(ros, board, nominal_rate=1000.0)
    streamer = Streamer(board, lambda k: frame(3 * k, gyro=(32767, 0, 0)))
    try:
        status = wait_status(received, 'driver', lambda s: 'lost' in s.message)
    finally:
        streamer.stop()
    assert status.level == DiagnosticStatus.WARN
    assert 'saturated' in status.message and 'nominal_rate' in status.message
    assert int(values(status)['samples_lost']) >= 2 * int(values(status)['seq_gaps']) > 0


def test_estimator_reports_input_rate_and_skips_by_reason(ros):
    received = ros.collect(DiagnosticArray, '/diagnostics')
    node = ros.start(ComplementaryEstimatorNode)
    publisher = ros.publisher(Imu, 'imu/data_raw')
    assert wait_for(lambda: ros.probe.count_subscribers('imu/data_raw') > 0)
    msg = Imu()
    msg.linear_acceleration.z = 9.8
    for k in range(20):
        msg.header.stamp.sec = 100 + k // 10
        msg.header.stamp.nanosec = (k % 10) * 100_000_000
        publisher.publish(msg)
        time.sleep(0.01)
    msg.linear_acceleration.y = float('nan')
    publisher.publish(msg)
    msg.linear_acceleration.y = msg.linear_acceleration.z = 0.0
    msg.header.stamp.sec = 200
    publisher.publish(msg)
    assert wait_for(lambda: node.received == 22)
    status = wait_status(received, 'complementary_estimator',
                         lambda s: values(s)['skipped'] == '2')
    report = values(status)
    assert report['skipped_nonfinite'] == '1' and report['skipped_zero_accel'] == '1'
    assert report['received'] == '22' and report['published'] == '20'
    assert status.level == DiagnosticStatus.WARN
    assert {'input_rate', 'skipped_nonpositive_dt', 'skipped_gap'} <= set(report)
    assert any('non-finite' in s.message and 'zero acceleration' in s.message
               for s in statuses(received, 'complementary_estimator'))
