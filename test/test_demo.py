"""The demo end to end: sim, driver and estimators as processes, live lines, RMS and a plot."""

import os
import signal
import subprocess
import sys
import time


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
