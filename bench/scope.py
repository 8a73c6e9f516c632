"""
Benchmark of the live scope: its CPU at 1 kHz input, and that the estimators lose nothing.

Run with ``./run bench scope``. Three runs of the same 1 kHz still session from the sim
(binary frames on a pseudo-terminal) through ``pipeline`` (driver and the three
estimators in one process): without the scope, with the scope serving but no page open,
and with the page open in a headless Chromium. For each: the CPU (% of one core, from
/proc) of the pipeline, the scope and the browser (every process of its tree) over the
middle of the session, and the samples the sim wrote, the driver framed and each estimator
received (from their final ``/diagnostics``). ``--screenshot PATH`` also saves the page.
"""

import argparse
import os
import pathlib
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import headless
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile

TICK = os.sysconf('SC_CLK_TCK')
ESTIMATORS = ('gyro_estimator', 'accel_estimator', 'complementary_estimator')


def cpu_seconds(pid: int) -> float:
    """Return the user + system CPU time (s) of a process, 0 when it is gone."""
    try:
        fields = pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / TICK


def tree(pid: int) -> list[int]:
    """Return ``pid`` and every process below it."""
    children: dict[int, list[int]] = {}
    for entry in pathlib.Path('/proc').iterdir():
        if entry.name.isdigit():
            try:
                parent = int((entry / 'stat').read_text().rsplit(')', 1)[1].split()[1])
            except OSError:
                continue
            children.setdefault(parent, []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        current = todo.pop()
        found.append(current)
        todo.extend(children.get(current, []))
    return found


def free_port() -> int:
    """Return a TCP port nothing listens on now."""
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


class Counters(Node):
    """Keep the latest values of every status on ``/diagnostics``, by status name."""

    def __init__(self) -> None:
        super().__init__('scope_bench')
        self.values: dict[str, dict[str, str]] = {}
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                 QoSProfile(depth=100))

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            self.values[status.name] = {kv.key: kv.value for kv in status.values}

    def count(self, node: str, key: str) -> int:
        """Return the latest ``key`` of the status of ``node`` (0 when not seen)."""
        status = next((v for name, v in self.values.items() if name.startswith(node + ':')),
                      {})
        return int(status.get(key, 0))


def spawn(work: pathlib.Path, name: str, args: list[str]) -> subprocess.Popen:
    """Start ``python -m minseg_tilt.<name> args`` with its output in work/<name>.log."""
    with open(work / f'{name}.log', 'w') as log:
        return subprocess.Popen([sys.executable, '-m', f'minseg_tilt.{name}', *args],
                                stdout=log, stderr=subprocess.STDOUT, cwd=work,
                                start_new_session=True)


def stop(process: subprocess.Popen) -> None:
    """Stop a process like Ctrl-C and wait for it."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=20)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def run(mode: str, deployment: str, rate: float, seconds: float, counters: Counters,
        work: pathlib.Path, screenshot: pathlib.Path | None) -> dict:
    """Play one session with ``mode`` none, scope or page; return its figures."""
    work.mkdir(parents=True, exist_ok=True)
    link = str(work / 'minseg')
    counters.values.clear()
    driver_args = ['--ros-args', '-p', f'port:={link}', '-p', 'reconnect_period:=0.05',
                   '-p', f'nominal_rate:={rate}']
    if deployment == 'pipeline':
        processes = {'pipeline': spawn(work, 'pipeline', driver_args)}
    else:
        processes = {name: spawn(work, name, []) for name in ESTIMATORS}
        processes['driver'] = spawn(work, 'driver', driver_args)
    page = None
    try:
        if mode != 'none':
            port = free_port()
            processes['scope'] = spawn(work, 'scope', ['--port', str(port)])
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not all(
                any(status.startswith(name + ':') for status in counters.values)
                for name in (*ESTIMATORS, 'driver')):
            time.sleep(0.2)
        # every subscriber of imu/data_raw matched before the first sample, so a count
        # below the driver's is a sample lost while streaming, not one sent before discovery
        subscribers = (0 if deployment == 'pipeline' else len(ESTIMATORS)) + (mode != 'none')
        while (time.monotonic() < deadline
               and counters.count_subscribers('/imu/data_raw') < subscribers):
            time.sleep(0.2)
        time.sleep(2.0)
        if mode == 'page':
            page = headless.browser(f'http://127.0.0.1:{port}/')
        processes['sim'] = spawn(work, 'sim', [
            '--ros-args', '-p', f'link:={link}', '-p', f'rate:={rate}', '-p', 'session:=still',
            '-p', f'still_duration:={seconds}', '-p', 'loop:=false'])
        time.sleep(seconds * 0.25)
        watched = {name: [p.pid] for name, p in processes.items() if name != 'sim'}
        if page is not None:
            watched['browser'] = tree(page.service.process.pid)
        before = {name: sum(cpu_seconds(pid) for pid in pids) for name, pids in watched.items()}
        start = time.monotonic()
        time.sleep(seconds * 0.5)
        elapsed = time.monotonic() - start
        if page is not None:
            watched['browser'] = tree(page.service.process.pid)  # renderers started meanwhile
        cpu = {name: 100.0 * (sum(cpu_seconds(pid) for pid in pids) - before[name]) / elapsed
               for name, pids in watched.items()}
        cpu['nodes'] = sum(value for name, value in cpu.items()
                           if name not in ('scope', 'browser'))
        if screenshot is not None and page is not None:
            screenshot.parent.mkdir(parents=True, exist_ok=True)
            page.save_screenshot(str(screenshot))
        deadline = time.monotonic() + seconds + 60.0
        while not sim_samples(work / 'sim.log') and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(2.5)  # two more diagnostics periods: the final counts
        figures = {'mode': mode, 'cpu': cpu, 'written': sim_samples(work / 'sim.log'),
                   'framed': counters.count('driver', 'frames'),
                   'received': {name: counters.count(name, 'received') for name in ESTIMATORS}}
        return figures
    finally:
        if page is not None:
            page.quit()
        for process in processes.values():
            stop(process)


def sim_samples(log: pathlib.Path) -> int:
    """Return the samples the sim says it wrote (its 'session ended after N samples' line)."""
    for line in log.read_text().splitlines():
        if 'session ended after' in line:
            return int(line.split('session ended after')[1].split()[0])
    return 0


def main() -> None:
    """Run the three modes and print the table."""
    parser = argparse.ArgumentParser(prog='bench scope', description=__doc__.splitlines()[1])
    parser.add_argument('--rate', type=float, default=1000.0, help='sample rate, Hz (1000)')
    parser.add_argument('--seconds', type=float, default=20.0, help='session length, s (20)')
    parser.add_argument('--screenshot', type=pathlib.Path, help='save the page here too')
    parser.add_argument('--deployment', choices=('separate', 'pipeline'), default='separate',
                        help='estimators as processes of their own (as ./run demo starts '
                        'them, default) or the pipeline executable')
    parser.add_argument('--modes', default='none,scope,page',
                        help='runs to make, of none, scope, page (default all three)')
    options = parser.parse_args()
    modes = options.modes.split(',')
    if 'page' in modes and not all(os.access(path, os.X_OK) for path in
                                   (headless.CHROMIUM, headless.CHROMEDRIVER)):
        print('bench scope: no /usr/bin/chromium and /usr/bin/chromedriver (apt-get install '
              'chromium chromium-driver); the page run is left out', file=sys.stderr)
        modes.remove('page')
    rclpy.init()
    counters = Counters()
    executor = SingleThreadedExecutor()
    executor.add_node(counters)
    spinning = threading.Event()
    spinning.set()

    def spin() -> None:
        while spinning.is_set():
            executor.spin_once(timeout_sec=0.05)
    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    results = []
    try:
        with tempfile.TemporaryDirectory(prefix='scope_bench_') as work:
            for mode in modes:
                print(f'bench scope: {mode}: {options.seconds:g} s at {options.rate:g} Hz ...',
                      file=sys.stderr, flush=True)
                results.append(run(mode, options.deployment, options.rate, options.seconds,
                                   counters,
                                   pathlib.Path(work) / mode,
                                   options.screenshot if mode == 'page' else None))
    except KeyboardInterrupt:
        print('bench scope: interrupted', file=sys.stderr)
    finally:
        spinning.clear()
        spinner.join(timeout=2.0)
        executor.shutdown()
        counters.destroy_node()
        rclpy.try_shutdown()
    print(f'{options.deployment}, {options.rate:g} Hz, {options.seconds:g} s; CPU in % of one '
          'core over the middle half of the session')
    print('| run | driver + estimators CPU | scope CPU | browser CPU | written | framed | '
          'received gyro / accel / complementary |')
    print('|---|---|---|---|---|---|---|')
    words = {'none': 'no scope', 'scope': 'scope, no page open', 'page': 'scope, page open'}
    for r in results:
        cpu = r['cpu']
        shown = [f'{cpu[name]:.1f}' if name in cpu else '-'
                 for name in ('nodes', 'scope', 'browser')]
        received = ' / '.join(str(r['received'][name]) for name in ESTIMATORS)
        print(f'| {words[r["mode"]]} | {" | ".join(shown)} | {r["written"]} | {r["framed"]} | '
              f'{received} |')


if __name__ == '__main__':
    main()
