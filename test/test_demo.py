"""The demo end to end: sim, driver and estimators as processes, live lines, RMS and a plot."""

import os
import signal
import subprocess
import sys
import threading
import time

from minseg_tilt.core.protocol import encode_frame, RawSample
from minseg_tilt.pty_board import PtyBoard


def test_demo_runs_the_pipeline_and_reports_rms_errors_and_a_plot(tmp_path):
    run = subprocess.run(
        [sys.executable, '-m', 'minseg_tilt.demo', '--duration', '12', '--out', str(tmp_path)],
        capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert 'Traceback' not in run.stdout + run.stderr
    assert 'truth' in run.stdout and 'complementary' in run.stdout
    counts = dict(part.split() for part in
                  run.stdout.split('samples received: ')[1].splitlines()[0].split(', '))
    assert all(int(n) > 100 for n in counts.values()), counts  # 12 s at 25 Hz
    rms = [line for line in run.stdout.splitlines() if line.strip().endswith(' deg')]
    assert len(rms) == 3 and 'nan' not in ' '.join(rms)
    assert (tmp_path / 'demo.png').stat().st_size > 20_000
    assert {'sim.log', 'driver.log', 'complementary_estimator.log'} <= {
        p.name for p in (tmp_path / 'logs').iterdir()}


def test_ctrl_c_ends_the_demo_cleanly_with_the_plot_written(tmp_path):
    demo = subprocess.Popen(
        [sys.executable, '-m', 'minseg_tilt.demo', '--out', str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (tmp_path / 'logs' / 'sim.log').exists():
        time.sleep(0.2)
    time.sleep(4.0)
    os.kill(demo.pid, signal.SIGINT)
    output, _ = demo.communicate(timeout=60)
    assert demo.returncode == 0, output
    assert 'Traceback' not in output
    assert 'plot written' in output and (tmp_path / 'demo.png').is_file()


def test_demo_on_a_board_port_shows_the_estimates_without_truth(tmp_path):
    with PtyBoard(link=str(tmp_path / 'board')) as board:
        stop = threading.Event()

        def stream() -> None:  # a board lying flat with the lab's 70-count gyro bias
            k = 0
            while not stop.wait(0.02):
                board.write(encode_frame(RawSample(accel=(0, 0, 8192), gyro=(70, 0, 0),
                                                   seq=k % 65536, t_us=20_000 * k)))
                k += 1
        writer = threading.Thread(target=stream, daemon=True)
        writer.start()
        try:
            run = subprocess.run(
                [sys.executable, '-m', 'minseg_tilt.demo', '--port', board.link,
                 '--rate', '50', '--duration', '10', '--out', str(tmp_path / 'out')],
                capture_output=True, text=True, timeout=120)
        finally:
            stop.set()
            writer.join()
    assert run.returncode == 0, run.stdout + run.stderr
    assert 'real board on' in run.stdout
    counts = dict(part.split() for part in
                  run.stdout.split('samples received: ')[1].splitlines()[0].split(', '))
    assert counts['truth'] == '0' and int(counts['complementary']) > 100, counts
    assert (tmp_path / 'out' / 'demo.png').is_file()
