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
import time

from minseg_tilt.core.estimators import wrap_angle
from minseg_tilt.core.simulation import lab_session
import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from std_msgs.msg import Float64

ESTIMATES = ('gyro', 'accel', 'complementary')
CONFIG = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'minseg_tilt.yaml'
END_AFTER_SILENCE = 1.5  # s without truth after the scripted session ends the demo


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
        for name in self.series:
            self.create_subscription(Float64, f'tilt/{name}', self._keeper(name),
                                     QoSProfile(depth=100))

    def _keeper(self, name: str):
        series = self.series[name]

        def keep(msg: Float64) -> None:
            series.t.append(time.monotonic() - self.start)
            series.value.append(msg.data)
        return keep


def aligned_errors(series: dict[str, Series]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """
    Return each estimate's (arrival time s, wrapped error rad) against the latest truth.

    The sim publishes the truth right after writing the sample, so the truth that arrived
    last before an estimate is the truth of that estimate's sample.
    """
    truth_t = np.asarray(series['truth'].t)
    truth = np.asarray(series['truth'].value)
    errors = {}
    for name in ESTIMATES:
        t = np.asarray(series[name].t)
        index = np.searchsorted(truth_t, t, side='right') - 1
        ok = index >= 0
        errors[name] = t[ok], wrap_angle(np.asarray(series[name].value)[ok] - truth[index[ok]])
    return errors


def rms_deg(error: np.ndarray) -> float:
    """Return the RMS of an error array (rad) in degrees, NaN when empty."""
    return math.degrees(math.sqrt(np.mean(error ** 2))) if error.size else math.nan


def plot(series: dict[str, Series], path: pathlib.Path) -> None:
    """Write the estimates and the truth over time (deg), and their errors, to ``path``."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot

    has_truth = bool(series['truth'].t)
    figure, axes = pyplot.subplots(2 if has_truth else 1, 1, sharex=True, squeeze=False,
                                   figsize=(11, 7 if has_truth else 4))
    top = axes[0, 0]
    if has_truth:
        top.plot(series['truth'].t, np.degrees(series['truth'].value), 'k', lw=2.5,
                 alpha=0.35, label='truth')
    for name in ESTIMATES:
        top.plot(series[name].t, np.degrees(series[name].value), lw=1, label=name)
    top.set_ylabel('tilt [deg]')
    top.legend(loc='upper right', ncol=4)
    top.grid(alpha=0.3)
    if has_truth:
        bottom = axes[1, 0]
        for name, (t, error) in aligned_errors(series).items():
            bottom.plot(t, np.degrees(error), lw=1, label=name)
        bottom.set_ylabel('error [deg]')
        bottom.grid(alpha=0.3)
        bottom.legend(loc='lower left', ncol=3)
    axes[-1, 0].set_xlabel('time [s]')
    figure.suptitle('minseg_tilt demo: gyro, accelerometer and complementary estimates')
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)


def start_processes(args, link: str, logs: pathlib.Path, scope: Scope,
                    executor) -> list[subprocess.Popen]:
    """
    Start the estimators and the driver, then (once they are up) the sim, if it is used.

    Return the processes in the order they should be stopped: estimators, driver, sim.
    """
    logs.mkdir(parents=True, exist_ok=True)
    params = ['--params-file', str(CONFIG)]
    commands = [(f'{name}_estimator', params) for name in ESTIMATES]
    commands.append(('driver', [*params, '-p', f'port:={args.port or link}',
                                '-p', f'nominal_rate:={args.rate}',
                                '-p', 'reconnect_period:=0.2']))
    processes = [spawn(name, ros_args, logs) for name, ros_args in commands]
    if args.port is None:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not all(
                scope.count_publishers(f'tilt/{name}') for name in ESTIMATES):
            executor.spin_once(timeout_sec=0.1)
        processes.append(spawn('sim', ['-p', f'link:={link}', '-p', f'rate:={args.rate}',
                                       '-p', 'loop:=false', '-p', f'protocol:={args.protocol}'],
                               logs))
    return processes


def spawn(name: str, ros_args: list[str], logs: pathlib.Path) -> subprocess.Popen:
    """Start ``python -m minseg_tilt.<name> --ros-args ...`` with its output in a log file."""
    with open(logs / f'{name}.log', 'w') as log:
        return subprocess.Popen(
            [sys.executable, '-m', f'minseg_tilt.{name}', '--ros-args', *ros_args],
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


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


def status_line(scope: Scope, elapsed: float) -> str:
    """Return the live line: time, truth and the three estimates in degrees."""
    values = '  '.join(f'{name} {scope.series[name].last_deg():7.1f}'
                       for name in ('truth', *ESTIMATES))
    return f't {elapsed:5.1f} s  [deg]  {values}'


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
    options = parser.parse_args(args)

    rclpy.init()
    start = time.monotonic()
    scope = Scope(start)
    executor = SingleThreadedExecutor()
    executor.add_node(scope)
    workdir = tempfile.mkdtemp(prefix='minseg_demo_')
    link = os.path.join(workdir, 'minseg')
    processes = start_processes(options, link, options.out / 'logs', scope, executor)
    start = scope.start = time.monotonic()  # the session starts with the sim's stream
    print(f'demo: {"real board on " + options.port if options.port else "simulated MinSeg"}; '
          f'node logs in {options.out / "logs"}; Ctrl-C to stop', flush=True)
    duration = options.duration
    interactive = sys.stdout.isatty()
    last_print = 0.0
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
            elapsed = time.monotonic() - start
            truth = scope.series['truth'].t
            if duration is not None and elapsed >= duration:
                break
            if (duration is None and options.port is None and truth
                    and elapsed - truth[-1] > END_AFTER_SILENCE):
                break
            if elapsed - last_print >= (0.2 if interactive else 2.0):
                last_print = elapsed
                end = '\r' if interactive else '\n'
                print(status_line(scope, elapsed), end=end, flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print()
        stop_processes(processes)
        executor.shutdown()
        scope.destroy_node()
        rclpy.try_shutdown()
    report(scope.series, options.out / 'demo.png')


def report(series: dict[str, Series], path: pathlib.Path) -> None:
    """Print the RMS error table and write the plot."""
    counts = ', '.join(f'{name} {len(s.t)}' for name, s in series.items())
    print(f'samples received: {counts}')
    if series['truth'].t:
        print('RMS error against the truth over the run:')
        for name, (_, error) in aligned_errors(series).items():
            print(f'  {name:>13}: {rms_deg(error):6.2f} deg')
    plot(series, path)
    print(f'plot written to {path}')


if __name__ == '__main__':
    main()
