"""The demo end to end: sim, driver and estimators as processes, live lines, RMS and a plot."""

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request

from minseg_tilt.core.protocol import encode_frame, RawSample
from minseg_tilt.core.simulation import lab_session, simulate
from minseg_tilt.demo import aligned_errors, estimate_offset, Series, truth_index
from minseg_tilt.pty_board import PtyBoard
import numpy as np
import pytest
from scope_session import child_environment


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def test_demo_runs_the_pipeline_serves_the_scope_and_reports_rms_errors_and_a_plot(tmp_path):
    port = free_port()
    demo = subprocess.Popen(
        [sys.executable, '-m', 'minseg_tilt.demo', '--duration', '14', '--out', str(tmp_path),
         '--scope-port', str(port)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=child_environment())  # the demo's scope inherits it
    page = ''
    deadline = time.monotonic() + 60
    while not page and time.monotonic() < deadline and demo.poll() is None:
        try:
            with urllib.request.urlopen(f'http://127.0.0.1:{port}/', timeout=2) as answer:
                page = answer.read().decode()
        except OSError:
            time.sleep(0.3)
    output, _ = demo.communicate(timeout=120)
    assert demo.returncode == 0, output
    assert '<title>minseg_tilt scope</title>' in page
    assert f'demo: live scope at http://127.0.0.1:{port}/' in output
    assert 'Traceback' not in output
    assert 'Traceback' not in (tmp_path / 'logs' / 'scope.log').read_text()
    lines = [line for line in output.splitlines() if line.startswith('t ')]
    truths = [line.split('truth')[1].split()[0] for line in lines]
    assert 'nan' not in truths[3:], lines  # the live truth from the first truth messages on
    run = subprocess.CompletedProcess(demo.args, demo.returncode, output, '')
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
        [sys.executable, '-m', 'minseg_tilt.demo', '--out', str(tmp_path), '--no-scope'],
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
    assert 'live scope' not in output and not (tmp_path / 'logs' / 'scope.log').exists()


def writers_of(folder) -> dict[int, str]:
    """Return {pid: log name} of every process with a log file in ``folder`` open."""
    found = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            for fd in os.listdir(f'/proc/{entry}/fd'):
                target = os.readlink(f'/proc/{entry}/fd/{fd}')
                if target.startswith(str(folder) + os.sep):
                    found[int(entry)] = os.path.basename(target)
        except OSError:   # gone, or not ours
            continue
    return found


def wait_for_writers(folder, names: set[str], demo: subprocess.Popen,
                     timeout: float = 60.0) -> dict[int, str]:
    """Wait until a child writes each log of ``names``; return {pid: log name} of children."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        # the demo itself holds a log open for a moment while it starts that child
        found = {pid: name for pid, name in writers_of(folder).items() if pid != demo.pid}
        if names <= set(found.values()):
            return found
        time.sleep(0.1)
    raise AssertionError(f'no process wrote {names - set(writers_of(folder).values())}')


def test_ctrl_c_while_the_pipeline_starts_stops_every_process_it_started(tmp_path):
    demo = subprocess.Popen(
        [sys.executable, '-m', 'minseg_tilt.demo', '--out', str(tmp_path), '--no-scope'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    logs = tmp_path / 'logs'
    # the driver has just been started; the sim follows once the estimators publish
    wait_for_writers(logs, {'driver.log', 'gyro_estimator.log'}, demo)
    os.kill(demo.pid, signal.SIGINT)
    output, _ = demo.communicate(timeout=60)
    assert demo.returncode == 0, output
    assert 'Traceback' not in output
    assert writers_of(logs) == {}, output


def test_a_process_of_the_pipeline_that_dies_ends_the_demo_with_a_line_naming_its_log(tmp_path):
    demo = subprocess.Popen(
        [sys.executable, '-m', 'minseg_tilt.demo', '--out', str(tmp_path), '--no-scope'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    logs = tmp_path / 'logs'
    writers = wait_for_writers(logs, {'sim.log'}, demo)
    os.kill(next(pid for pid, name in writers.items() if name == 'sim.log'), signal.SIGKILL)
    output, _ = demo.communicate(timeout=60)
    assert demo.returncode == 0, output
    assert f'demo: sim ended early (exit status -9); see {logs / "sim.log"}' in output
    assert 'plot written' in output and 'Traceback' not in output
    assert writers_of(logs) == {}, output


@pytest.mark.parametrize('option, message', [
    (['--rate', '2000'], '--rate must be in 1 ... 1000 Hz, got 2000'),
    (['--rate', '0'], '--rate must be in 1 ... 1000 Hz, got 0'),
    (['--duration', 'inf'], '--duration must be a positive number of seconds, got inf'),
])
def test_an_option_out_of_range_is_refused_before_anything_starts(tmp_path, option, message):
    run = subprocess.run(
        [sys.executable, '-m', 'minseg_tilt.demo', '--out', str(tmp_path), '--no-scope',
         *option], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert message in run.stderr and 'Traceback' not in run.stderr
    assert not (tmp_path / 'logs').exists()


def test_with_a_board_port_the_rate_is_the_drivers_not_the_sims(tmp_path):
    run = subprocess.run(
        [sys.executable, '-m', 'minseg_tilt.demo', '--out', str(tmp_path), '--no-scope',
         '--port', str(tmp_path / 'no_board'), '--rate', '2000', '--duration', '0.5'],
        capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert 'real board on' in run.stdout and 'Traceback' not in run.stderr
    assert '--rate must be' not in run.stderr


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
                 '--rate', '50', '--duration', '10', '--out', str(tmp_path / 'out'),
                 '--no-scope'],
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


RATE = 25.0
PERIOD = 1.0 / RATE
TRUTH = simulate(lab_session(), RATE).truth  # the lab session: 10 s flat, then it moves


def stream(first: int, count: int, lag: float, values) -> Series:
    """Return a Series of samples first ... first + count - 1 arriving lag s after sample k."""
    series = Series()
    series.t = [k * PERIOD + lag for k in range(first, first + count)]
    series.value = [float(values[k]) for k in range(first, first + count)]
    return series


@pytest.mark.parametrize('first', [0, 30, 255, 700])
def test_truth_index_places_a_received_run_in_the_session(first):
    assert truth_index(TRUTH[first:first + 400], TRUTH) == first


def test_truth_index_waits_while_every_received_value_lies_on_a_hold():
    assert truth_index(TRUTH[10:60], TRUTH) is None  # flat: 0 rad at every sample
    assert truth_index(np.array([]), TRUTH) is None


def test_truth_index_refuses_a_run_that_is_not_the_sessions():
    received = TRUTH[300:400].copy()
    received[50] += 1e-3
    assert truth_index(received, TRUTH) is None


@pytest.mark.parametrize('first_estimate, first_truth, lag', [
    (0, 0, 0.004), (0, 75, 0.004), (17, 75, 0.030), (90, 40, 0.012), (0, 3, 0.0)])
def test_estimate_offset_finds_the_sample_of_the_first_estimate(first_estimate, first_truth, lag):
    estimates = stream(first_estimate, 600, lag, TRUTH)
    truth = stream(first_truth, 600, 0.001, TRUTH)
    assert estimate_offset(np.array(estimates.t), np.array(truth.t), first_truth) == \
        first_estimate


def test_a_perfect_estimate_has_no_error_when_its_message_is_taken_after_the_next_truth():
    """
    Pairing by arrival gave a perfect estimator errors of a sample's motion (the spikes).

    Estimates arrive 4 ms after their sample, but every tenth is taken 45 ms late (the demo's
    executor busy), after the truth of the next sample. The truth messages of the first
    3 s were lost while DDS discovered the sim.
    """
    series = {'truth': stream(75, 1000, 0.001, TRUTH)}
    for name in ('gyro', 'accel', 'complementary'):
        series[name] = stream(0, 1075, 0.004, TRUTH)
        series[name].t = [t + (0.041 if k % 10 == 9 else 0.0)
                          for k, t in enumerate(series[name].t)]
    for t, error in aligned_errors(series, TRUTH).values():
        assert t.size == 1075  # every estimate has its truth, the first 3 s included
        np.testing.assert_array_equal(error, 0.0)
    truth_t = np.array(series['truth'].t)
    by_arrival = np.searchsorted(truth_t, np.array(series['accel'].t), side='right') - 1 + 75
    wrong = by_arrival[75:] != np.arange(75, 1075)
    assert wrong.sum() == 100  # what the demo did: a tenth paired with the next sample
    assert np.degrees(np.abs(TRUTH[by_arrival[75:]] - TRUTH[75:1075]).max()) > 2.0


def test_without_the_sessions_truth_the_received_truth_is_paired_by_sample():
    series = {'truth': stream(75, 300, 0.001, TRUTH)}
    for name in ('gyro', 'accel', 'complementary'):
        series[name] = stream(0, 375, 0.02, TRUTH)
    for t, error in aligned_errors(series, None).values():
        assert t.size == 300 and math.isclose(t[0], 75 * PERIOD + 0.02)
        np.testing.assert_array_equal(error, 0.0)
