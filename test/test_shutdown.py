"""Ctrl-C while streaming: exit code 0, no traceback, the serial port released."""

import os
import random
import signal
import subprocess
import sys
import threading
import time

from minseg_tilt.core.protocol import encode_frame, RawSample
from minseg_tilt.driver import DriverNode
from minseg_tilt.pty_board import PtyBoard
import pytest
from rclpy.parameter import Parameter
from ros_harness import wait_for


def frame(k: int) -> bytes:
    return encode_frame(RawSample((0, 0, 8192), (5, 0, 0), 0, k % 65536, 1000 * k))


@pytest.fixture
def streaming_board(tmp_path):
    """Yield a board that streams binary frames at about 1 kHz."""
    stop = threading.Event()
    with PtyBoard(link=str(tmp_path / 'minseg')) as board:
        def run() -> None:
            k = 0
            while not stop.wait(0.001):
                board.write(frame(k))
                k += 1
        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        yield board
        stop.set()
        thread.join()


def handles_on(path: str) -> int:
    """Return how many descriptors of this process are open on ``path``."""
    count = 0
    for fd in os.listdir('/proc/self/fd'):
        try:
            count += os.readlink(f'/proc/self/fd/{fd}') == path
        except OSError:
            pass
    return count


def test_destroying_the_driver_releases_the_port(ros, streaming_board):
    board = streaming_board
    own = handles_on(board.path)  # the board keeps a descriptor of its own
    driver = ros.start(DriverNode, parameter_overrides=[
        Parameter('port', value=board.link), Parameter('protocol', value='binary')])
    assert wait_for(lambda: driver.connected and driver.parser.counters.frames > 10)
    assert handles_on(board.path) == own + 1
    ros.executor.remove_node(driver)
    driver.destroy_node()
    assert handles_on(board.path) == own
    assert not driver.connected


def run_and_interrupt(module: str, port: str, after_start: float) -> tuple[int, str]:
    """Start ``module``, send SIGINT ``after_start`` s after it opened the port; return rc, err."""
    process = subprocess.Popen(
        [sys.executable, '-m', module, '--ros-args', '-p', f'port:={port}',
         '-p', 'protocol:=binary', '-p', 'reconnect_period:=0.05'],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    opened = threading.Event()

    def read() -> None:
        for line in process.stderr:
            lines.append(line)
            if 'reading ' in line:
                opened.set()
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert opened.wait(30.0), ''.join(lines)
        time.sleep(after_start)
        process.send_signal(signal.SIGINT)
        returncode = process.wait(timeout=15.0)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    reader.join(timeout=5.0)
    return returncode, ''.join(lines)


@pytest.mark.parametrize('module', ['minseg_tilt.driver', 'minseg_tilt.pipeline'])
def test_ctrl_c_at_random_moments_exits_0_without_a_traceback(streaming_board, module):
    rng = random.Random(module)
    for after_start in (0.0, rng.uniform(0.0, 0.2), rng.uniform(0.2, 1.0)):
        returncode, stderr = run_and_interrupt(module, streaming_board.link, after_start)
        assert returncode == 0, stderr
        assert 'Traceback' not in stderr and 'Error' not in stderr, stderr


def test_ctrl_c_while_waiting_for_a_missing_port_exits_0(tmp_path):
    process = subprocess.Popen(
        [sys.executable, '-m', 'minseg_tilt.driver', '--ros-args',
         '-p', f'port:={tmp_path / "absent"}', '-p', 'reconnect_period:=5.0'],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30.0
        text = ''
        while 'retrying' not in text and time.monotonic() < deadline:
            text += process.stderr.readline()
        process.send_signal(signal.SIGINT)
        _, rest = process.communicate(timeout=15.0)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, text + rest
    assert 'Traceback' not in text + rest
