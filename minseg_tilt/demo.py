"""
``demo``: the whole pipeline live, then a plot and each estimator's RMS error.

Starts the simulated MinSeg (or uses a real board with ``--port``), the driver and the three
estimators as separate ROS processes talking over DDS, shows their estimates beside the true
angle in the terminal (degrees), and at the end writes a plot like the lab's scope views.
"""

import argparse
import math
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import threading
import time

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
from minseg_tilt import driver, sim
from minseg_tilt.core.estimators import wrap_angle
from minseg_tilt.core.simulation import lab_session, simulate
from minseg_tilt.parameters import Spec
from minseg_tilt.scope_address import DEFAULT_HOST as SCOPE_HOST, DEFAULT_PORT, port_problem
import numpy as np
import rclpy
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64

ESTIMATES = ('gyro', 'accel', 'complementary')
CHECKOUT_CONFIG = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'minseg_tilt.yaml'
END_AFTER_SILENCE = 1.5  # s without truth after the scripted session ends the demo
ARRIVAL_TOLERANCE = 0.002  # s an estimate may be taken before its truth (callback order)
OFFSET_AFTER = 10  # truth messages received before the live line measures the pairing


def rate_limits(specs: tuple[Spec, ...]) -> tuple[float, float]:
    """Return the (low, high) Hz a node's ``rate`` or ``nominal_rate`` descriptor allows."""
    return next(spec.limits for spec in specs if spec.name in ('rate', 'nominal_rate'))


def shipped_config() -> pathlib.Path:
    """Return the shipped parameter file: the installed package's (colcon), else the checkout's."""
    try:
        installed = pathlib.Path(get_package_share_directory('minseg_tilt'))
    except (PackageNotFoundError, OSError):  # not installed, or no ament environment
        return CHECKOUT_CONFIG
    path = installed / 'config' / 'minseg_tilt.yaml'
    return path if path.is_file() else CHECKOUT_CONFIG


class Series:
    """Values of one topic with their arrival times (s since the demo started)."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.value: list[float] = []

    def last_deg(self) -> float:
        """Return the latest value in degrees, NaN before the first."""
        return math.degrees(self.value[-1]) if self.value else math.nan


class Scope(Node):
    """Subscribe to ``tilt/truth`` and the three estimates; keep every value."""

    def __init__(self, start: float) -> None:
        super().__init__('demo_scope')
        self.start = start
        self.series = {name: Series() for name in ('truth', *ESTIMATES)}
        self._offset: int | None = None  # truth message of the first complementary estimate
        for name in self.series:
            self.create_subscription(Float64, f'tilt/{name}', self._keeper(name),
                                     QoSProfile(depth=100))

    def truth_deg(self) -> float:
        """
        Return the true angle (deg) of the sample of the latest complementary estimate.

        The offset between the estimates and the truth messages is measured once enough
        truth has arrived, and kept. NaN before the first truth message (the final report
        and the plot pair those samples too, from the session's own truth).
        """
        estimates, truth = self.series['complementary'], self.series['truth']
        if self._offset is None and len(truth.t) >= OFFSET_AFTER:
            self._offset = estimate_offset(np.asarray(estimates.t), np.asarray(truth.t), 0)
        if self._offset is None or not estimates.t:
            return truth.last_deg()
        k = min(len(estimates.t) - 1 + self._offset, len(truth.value) - 1)
        return math.degrees(truth.value[k]) if k >= 0 else math.nan

    def _keeper(self, name: str):
        series = self.series[name]

        def keep(msg: Float64) -> None:
            series.t.append(time.monotonic() - self.start)
            series.value.append(msg.data)
        return keep


def truth_index(received: np.ndarray, truth: np.ndarray) -> int | None:
    """
    Return the index in ``truth`` (the session's true angles) of the first received value.

    The received values are a run of the session's own, from wherever the subscription
    matched. A value that occurs once in the session (one on a slope, not on a hold) fixes
    where the run starts, and the whole run must then agree exactly. None when no received
    value is unique yet (the run lies on a hold) or the run does not agree.
    """
    received = np.asarray(received, dtype=float)
    values, counts = np.unique(truth, return_counts=True)
    unique = set(values[counts == 1].tolist())
    k = next((k for k, v in enumerate(received.tolist()) if v in unique), None)
    if k is None:
        return None
    start = int(np.flatnonzero(truth == received[k])[0]) - k
    if start < 0 or not np.array_equal(truth[start:start + received.size], received):
        return None
    return start


def estimate_offset(estimate_t: np.ndarray, truth_t: np.ndarray, first_truth: int,
                    search: int = 250) -> int:
    """
    Return the sample index of an estimator's first message.

    Each estimate is published once per sample, so message m is sample m + offset;
    ``truth_t[k]`` is the arrival (s) of the truth of sample ``first_truth + k``. The sim
    publishes a sample's truth as it writes the sample, and its estimate arrives after a trip
    through the driver and the estimator: the offset is the one whose estimates arrive
    after their truths (median) by the least. Pairing with a later sample would have them
    arrive before it, so this holds while that trip takes less than a sample period.
    """
    best, best_lag = 0, math.inf
    for offset in range(-search, search + 1):
        k = np.arange(estimate_t.size) + offset - first_truth  # index into truth_t
        ok = (k >= 0) & (k < truth_t.size)
        if ok.sum() < min(10, estimate_t.size):
            continue
        lag = float(np.median(estimate_t[ok] - truth_t[k[ok]]))
        if -ARRIVAL_TOLERANCE <= lag < best_lag:
            best, best_lag = offset, lag
    return best


def paired_truth(series: dict[str, Series], truth: np.ndarray | None
                 ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """
    Return the true angles and the index into them of every estimate (paired by sample).

    ``truth`` is the session's true angle of every sample, None on a board. When the
    received truth places itself in the session, every estimate gets the truth of its own
    sample, including the first seconds whose truth messages were lost while DDS discovered
    the sim; else (a run that never left a hold, a board) the received truth messages are
    the truth, and the estimates before the first of them have none (index -1).
    """
    received = np.asarray(series['truth'].value, dtype=float)
    first = truth_index(received, truth) if truth is not None else None
    if first is None:
        truth, first = received, 0
    truth_t = np.asarray(series['truth'].t)
    indices = {}
    for name in ESTIMATES:
        t = np.asarray(series[name].t)
        if truth_t.size == 0:
            indices[name] = np.full(t.size, -1)
            continue
        index = np.arange(t.size) + estimate_offset(t, truth_t, first)
        indices[name] = np.where(index < truth.size, index, -1)
    return truth, indices


def aligned_errors(series: dict[str, Series], truth: np.ndarray | None
                   ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """
    Return each estimate's (arrival time s, wrapped error rad) against the truth of its sample.

    Pairing an estimate with the truth that arrived last before it instead pairs it with
    the next sample's truth whenever that overtakes the estimate on the way (a 250 deg/s
    turn is 10 deg a sample at 25 Hz), and leaves the samples before the demo's truth
    subscription matched without a truth.
    """
    truth, indices = paired_truth(series, truth)
    errors = {}
    for name, index in indices.items():
        ok = index >= 0
        errors[name] = (np.asarray(series[name].t)[ok],
                        wrap_angle(np.asarray(series[name].value)[ok] - truth[index[ok]]))
    return errors


def rms_deg(error: np.ndarray) -> float:
    """Return the RMS of an error array (rad) in degrees, NaN when empty."""
    return math.degrees(math.sqrt(np.mean(error ** 2))) if error.size else math.nan


def plot(series: dict[str, Series], path: pathlib.Path, truth: np.ndarray | None) -> None:
    """
    Write the estimates and the truth over time (deg), and their errors, to ``path``.

    ``truth`` is the true angle of every sample of the simulated session, None on a board.
    """
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot

    errors = aligned_errors(series, truth)
    has_truth = any(t.size for t, _ in errors.values())
    figure, axes = pyplot.subplots(2 if has_truth else 1, 1, sharex=True, squeeze=False,
                                   figsize=(11, 7 if has_truth else 4))
    top = axes[0, 0]
    if has_truth:
        angles, indices = paired_truth(series, truth)
        ok = indices['complementary'] >= 0
        top.plot(np.asarray(series['complementary'].t)[ok],
                 np.degrees(angles[indices['complementary'][ok]]), 'k', lw=2.5, alpha=0.35,
                 label='truth')
    for name in ESTIMATES:
        top.plot(series[name].t, np.degrees(series[name].value), lw=1, label=name)
    top.set_ylabel('tilt [deg]')
    top.legend(loc='upper right', ncol=4)
    top.grid(alpha=0.3)
    if has_truth:
        bottom = axes[1, 0]
        for name, (t, error) in errors.items():
            bottom.plot(t, np.degrees(error), lw=1, label=name)
        bottom.set_ylabel('error [deg]')
        bottom.grid(alpha=0.3)
        bottom.legend(loc='lower left', ncol=3)
    axes[-1, 0].set_xlabel('time [s]')
    figure.suptitle('minseg_tilt demo: gyro, accelerometer and complementary estimates')
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)


def start_processes(args: argparse.Namespace, link: str, logs: pathlib.Path, scope: Scope,
                    executor: Executor, processes: list[subprocess.Popen],
                    stop: threading.Event) -> None:
    """
    Start the estimators and the driver, then (once they are up) the sim, if it is used.

    Each process is added to ``processes`` as soon as it runs, in the order they should be
    stopped (estimators, driver, sim), so that Ctrl-C during the start stops them all;
    ``stop`` (set by Ctrl-C) ends the start between two processes.
    """
    logs.mkdir(parents=True, exist_ok=True)
    params = ['--params-file', str(shipped_config())]
    commands = [(f'{name}_estimator', params) for name in ESTIMATES]
    commands.append(('driver', [*params, '-p', f'port:={args.port or link}',
                                '-p', f'nominal_rate:={args.rate}',
                                '-p', 'reconnect_period:=0.2']))
    for name, ros_args in commands:
        if stop.is_set():
            return
        processes.append(spawn(name, ros_args, logs))
    if args.port is None:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not all(
                scope.count_publishers(f'tilt/{name}') for name in ESTIMATES):
            executor.spin_once(timeout_sec=0.1)
            if exited(processes) or stop.is_set():
                return
        processes.append(spawn('sim', ['-p', f'link:={link}', '-p', f'rate:={args.rate}',
                                       '-p', 'loop:=false', '-p', f'protocol:={args.protocol}'],
                               logs))


def exited(processes: list[subprocess.Popen]) -> subprocess.Popen | None:
    """Return the first process of the pipeline (not the scope) that has ended, else None."""
    return next((process for process in processes
                 if process.poll() is not None and process_name(process) != 'scope'), None)


def spawn(name: str, ros_args: list[str], logs: pathlib.Path) -> subprocess.Popen:
    """Start ``python -m minseg_tilt.<name> --ros-args ...`` with its output in a log file."""
    with open(logs / f'{name}.log', 'w') as log:
        return subprocess.Popen(
            [sys.executable, '-m', f'minseg_tilt.{name}', '--ros-args', *ros_args],
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def start_scope(port: int, logs: pathlib.Path) -> subprocess.Popen | None:
    """Start ``scope`` on 127.0.0.1:``port`` and print its address; None when it cannot."""
    problem = port_problem(SCOPE_HOST, port)
    if problem is not None:
        print(f'demo: no live scope: {problem} (--scope-port to choose another)', flush=True)
        return None
    logs.mkdir(parents=True, exist_ok=True)
    with open(logs / 'scope.log', 'w') as log:
        viewer = subprocess.Popen(
            [sys.executable, '-m', 'minseg_tilt.scope', '--host', SCOPE_HOST, '--port',
             str(port)], stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    print(f'demo: live scope at http://{SCOPE_HOST}:{port}/ (open it in a browser)', flush=True)
    return viewer


def stop_processes(processes: list[subprocess.Popen]) -> None:
    """Stop the pipeline like Ctrl-C would, in order, and wait for every process."""
    for process in processes:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
    for process in processes:
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def status_line(scope: Scope, elapsed: float) -> str:
    """Return the live line: time, the truth of the latest sample and the three estimates."""
    shown = scope.truth_deg()
    values = '  '.join(f'{name} {scope.series[name].last_deg():7.1f}' for name in ESTIMATES)
    return f't {elapsed:5.1f} s  [deg]  truth {shown:7.1f}  {values}'


def main(args: list[str] | None = None) -> None:
    """Run the demo; see ``--help``."""
    parser = argparse.ArgumentParser(prog='demo', description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float,
                        help='seconds to run (default: the scripted session, '
                        f'{lab_session().duration:.0f} s; with --port until Ctrl-C)')
    parser.add_argument('--port', help='serial device of a real MinSeg instead of the sim')
    parser.add_argument('--rate', type=float, default=25.0,
                        help="sample rate in Hz (the sim's; the board's with --port)")
    parser.add_argument('--protocol', default='binary', choices=('binary', 'csv', 'i2cdevlib'),
                        help='wire format the sim streams')
    parser.add_argument('--out', type=pathlib.Path, default=pathlib.Path('out'),
                        help='folder for the plot and the node logs')
    parser.add_argument('--scope-port', type=int, default=DEFAULT_PORT,
                        help=f'port of the live scope on 127.0.0.1 (default {DEFAULT_PORT})')
    parser.add_argument('--no-scope', action='store_true',
                        help='do not serve the live scope in the browser')
    options = parser.parse_args(args)
    if not 1 <= options.scope_port <= 65535:
        parser.error(f'--scope-port must be in 1 ... 65535, got {options.scope_port}')
    # the sim's rate range, or with a board on --port the driver's nominal_rate range
    low, high = rate_limits(sim.SPECS if options.port is None else driver.SPECS)
    if not low <= options.rate <= high:
        parser.error(f'--rate must be in {low:g} ... {high:g} Hz, got {options.rate:g}')
    if options.duration is not None and not 0.0 < options.duration < math.inf:
        parser.error(f'--duration must be a positive number of seconds, got {options.duration}')

    # Ctrl-C (and SIGTERM) only set a flag the loops check: raised as KeyboardInterrupt in the
    # middle of starting a process, it would leave that process running unseen
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    # The sim plays the lab session once (loop false): the true angle of every sample.
    truth_angles = None if options.port else simulate(lab_session(), options.rate).truth
    logs = options.out / 'logs'
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    start = time.monotonic()
    scope = Scope(start)
    executor = SingleThreadedExecutor()
    executor.add_node(scope)
    processes: list[subprocess.Popen] = []
    ended = None
    with tempfile.TemporaryDirectory(prefix='minseg_demo_') as workdir:
        try:
            viewer = None if options.no_scope else start_scope(options.scope_port, logs)
            if viewer is not None:
                processes.append(viewer)
            start_processes(options, os.path.join(workdir, 'minseg'), logs, scope, executor,
                            processes, stop)
            ended = exited(processes)
            if ended is None and not stop.is_set():
                ended = run_session(options, scope, executor, processes, stop)
        except ExternalShutdownException:
            pass
        finally:
            print()
            stop_processes(processes)
            executor.shutdown()
            scope.destroy_node()
            rclpy.try_shutdown()
    if ended is not None:
        name = process_name(ended)
        print(f'demo: {name} ended early (exit status {ended.returncode}); see '
              f'{logs / (name + ".log")}', file=sys.stderr)
    report(scope.series, options.out / 'demo.png', truth_angles)


def run_session(options: argparse.Namespace, scope: Scope, executor: Executor,
                processes: list[subprocess.Popen],
                stop: threading.Event) -> subprocess.Popen | None:
    """
    Show the live line until the session ends; return the process that ended early, if any.

    The session ends after ``--duration`` s, when the truth stops (the scripted session is
    over), when a process of the pipeline exits, or on Ctrl-C (``stop``).
    """
    start = scope.start = time.monotonic()  # the session starts with the sim's stream
    print(f'demo: {"real board on " + options.port if options.port else "simulated MinSeg"}; '
          f'node logs in {options.out / "logs"}; Ctrl-C to stop', flush=True)
    interactive = sys.stdout.isatty()
    last_print = 0.0
    while rclpy.ok() and not stop.is_set():
        ended = exited(processes)
        if ended is not None:
            return ended
        executor.spin_once(timeout_sec=0.05)
        elapsed = time.monotonic() - start
        truth_arrivals = scope.series['truth'].t
        if options.duration is not None and elapsed >= options.duration:
            break
        if (options.duration is None and options.port is None and truth_arrivals
                and elapsed - truth_arrivals[-1] > END_AFTER_SILENCE):
            break
        if elapsed - last_print >= (0.2 if interactive else 2.0):
            last_print = elapsed
            print(status_line(scope, elapsed), end='\r' if interactive else '\n', flush=True)
    return None


def process_name(process: subprocess.Popen) -> str:
    """Return the executable a process of the pipeline runs (``python -m minseg_tilt.X``)."""
    return process.args[2].rsplit('.', 1)[-1]


def report(series: dict[str, Series], path: pathlib.Path, truth: np.ndarray | None) -> None:
    """Print the RMS error table (each estimate against the truth of its sample), plot."""
    counts = ', '.join(f'{name} {len(s.t)}' for name, s in series.items())
    print(f'samples received: {counts}')
    if series['truth'].t:
        print('RMS error against the truth over the run:')
        for name, (_, error) in aligned_errors(series, truth).items():
            print(f'  {name:>13}: {rms_deg(error):6.2f} deg')
    plot(series, path, truth)
    print(f'plot written to {path}')


if __name__ == '__main__':
    main()
