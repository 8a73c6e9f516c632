"""
Benchmark of the live path: serial write to ``tilt/complementary``, CPU per node, batch replay.

Run with ``./run bench live``. Every figure is measured in this run on this machine:

* the floor: a bare ``Imu`` publish -> subscribe between two processes at 1 kHz;
* for each deployment (``separate``: driver, the three lab estimators and the Kalman
  estimator as five processes;
  ``pipeline``: all four in one process) and rate (100, 500, 1000 Hz, binary frames): the
  latency from the write of a frame into a pseudo-terminal to the arrival of its
  ``tilt/complementary`` message at a subscriber in a process of its own (p50, p99, max),
  samples lost, and the CPU (% of one core, from /proc) of every process;
* the highest rate each deployment sustains with no sample lost (rates doubled from 1 kHz);
* batch replay of a one-hour 1 kHz recording (3.6 M samples) through the three estimators.

``--soak MIN`` streams 1 kHz for MIN minutes instead and reports the resident memory of
every node at the start and the end. The table is printed and written to
``out/live.md`` and ``out/live.json``.
"""

import argparse
import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time

from minseg_tilt.core.estimators import AccelTilt, ComplementaryFilter, GyroIntegrator
from minseg_tilt.core.kalman import TiltKalman
from minseg_tilt.core.protocol import encode_frame, RawSample
from minseg_tilt.pty_board import PtyBoard
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]

DEPLOYMENTS = {
    'separate': ['driver', 'gyro_estimator', 'accel_estimator', 'complementary_estimator',
                 'kalman_estimator'],
    'pipeline': ['pipeline'],
}
BAUD = 500_000  # a 25-byte frame at 1 kHz needs 250 kbit/s; the pty carries any rate
PAUSE = 0.3  # s without frames between warm-up and measurement (below max_gap = 0.5 s)
WARMUP = 2.0  # s of frames streamed before the measurement
TICK = os.sysconf('SC_CLK_TCK')
PAGE = os.sysconf('SC_PAGE_SIZE')


def frame(k: int, rate: float) -> bytes:
    """Return frame k of a board sampling at rate Hz, rocking about x (±4 g, ±250 °/s)."""
    t = k / rate  # s of device time
    angle = 0.3 * math.sin(5.0 * t)
    return encode_frame(RawSample(
        accel=(12, round(8192 * math.sin(angle)), round(8192 * math.cos(angle))),
        gyro=(round(1.5 * math.cos(5.0 * t) * 32768 / math.radians(250)), -4, 3),
        temp=-1500, seq=k % 65536, t_us=round(t * 1e6) % 2 ** 32))


def cpu_seconds(pid: int) -> float:
    """Return the user + system CPU time (s) process pid has used."""
    with open(f'/proc/{pid}/stat') as stat:
        fields = stat.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def rss_mib(pid: int) -> float:
    """Return the resident memory (MiB) of process pid."""
    with open(f'/proc/{pid}/statm') as statm:
        return int(statm.read().split()[1]) * PAGE / 2 ** 20


def percentiles(latency_s: np.ndarray) -> dict:
    """Return p50, p99 and max of latencies (s) in ms."""
    if len(latency_s) == 0:
        return {'p50_ms': math.nan, 'p99_ms': math.nan, 'max_ms': math.nan}
    return {'p50_ms': float(np.percentile(latency_s, 50) * 1e3),
            'p99_ms': float(np.percentile(latency_s, 99) * 1e3),
            'max_ms': float(latency_s.max() * 1e3)}


class Process:
    """A child process whose stderr is collected on a thread."""

    def __init__(self, argv: list[str], name: str) -> None:
        self.name = name
        self.lines: list[str] = []
        self.popen = subprocess.Popen(  # Ctrl-C reaches it even from a background bench
            argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for line in self.popen.stdout:
            self.lines.append(line)

    def wait_line(self, text: str, timeout: float = 60.0) -> None:
        """Wait until a line of the output contains text."""
        deadline = time.monotonic() + timeout
        while not any(text in line for line in list(self.lines)):
            if time.monotonic() > deadline or self.popen.poll() is not None:
                raise RuntimeError(f'{self.name}: no "{text}":\n' + ''.join(self.lines))
            time.sleep(0.02)

    def stop(self) -> int:
        """Send SIGINT, wait for the exit and return the exit code."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
        try:
            return self.popen.wait(timeout=20.0)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            return self.popen.wait()


def node_argv(executable: str, port: str, rate: float) -> list[str]:
    """Return the command line of one of the package's executables, set up for the bench."""
    return [sys.executable, '-m', f'minseg_tilt.{executable}', '--ros-args',
            '-p', f'port:={port}', '-p', 'protocol:=binary', '-p', f'baud:={BAUD}',
            '-p', f'nominal_rate:={rate:.1f}', '--log-level', 'warn',
            '--log-level', 'driver:=info']


def sink_argv(topic: str, out: pathlib.Path) -> list[str]:
    """Return the command line of the subscriber that records arrival times."""
    return [sys.executable, __file__, '--role', 'sink', '--topic', topic, '--out', str(out)]


class Writer:
    """Write frames into a pseudo-terminal at a fixed rate, recording each write time."""

    def __init__(self, board: PtyBoard, rate: float) -> None:
        self.board = board
        self.rate = rate
        self.period = 1.0 / rate
        self.k = 0
        self.short_writes = 0

    def run(self, duration: float, times: list | None = None) -> None:
        """Stream for duration s; append the CLOCK_MONOTONIC ns of each write to times."""
        start = time.monotonic()
        count = round(duration / self.period)
        for n in range(count):
            delay = start + n * self.period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            data = frame(self.k, self.rate)
            if times is not None:
                times.append(time.monotonic_ns())
            if self.board.write(data) != len(data):
                self.short_writes += 1
            self.k += 1


def run_chain(deployment: str, rate: float, duration: float, work: pathlib.Path,
              soak_minutes: float = 0.0) -> dict:
    """Measure one deployment at one rate; return its figures."""
    link = str(work / f'minseg-{deployment}-{rate:g}')
    out = work / f'sink-{deployment}-{rate:g}.json'
    with PtyBoard(link=link) as board:
        sink = Process(sink_argv('tilt/complementary', out), 'sink')
        nodes = [Process(node_argv(name, link, rate), name) for name in DEPLOYMENTS[deployment]]
        try:
            sink.wait_line('sink ready')
            nodes[0].wait_line('reading ')
            writer = Writer(board, rate)
            warm_deadline = time.monotonic() + 60.0
            while not out.with_suffix('.first').exists():
                writer.run(0.2)
                if time.monotonic() > warm_deadline:
                    raise RuntimeError('no tilt/complementary during warm-up')
            writer.run(WARMUP)
            time.sleep(PAUSE)
            pids = [sink.popen.pid] + [n.popen.pid for n in nodes]
            cpu0 = {pid: cpu_seconds(pid) for pid in pids}
            rss0 = {pid: rss_mib(pid) for pid in pids}
            wall0 = time.monotonic()
            writes: list[int] = []
            writer.run(soak_minutes * 60.0 if soak_minutes else duration, writes)
            wall = time.monotonic() - wall0
            cpu = {pid: (cpu_seconds(pid) - cpu0[pid]) / wall * 100.0 for pid in pids}
            rss1 = {pid: rss_mib(pid) for pid in pids}
            time.sleep(1.0)  # let the last messages arrive
        finally:
            codes = [n.stop() for n in nodes]
            sink.stop()
    arrivals = np.array(json.loads(out.read_text())['arrivals'], dtype=np.int64)
    # Warm-up frames went out at least PAUSE s before the first measured one: unless its
    # latency exceeds PAUSE, every message that arrives after that write is a measured one.
    measured = arrivals[arrivals >= writes[0]] if writes else arrivals[:0]
    sent = len(writes)
    lost = sent - len(measured)
    n = min(sent, len(measured))
    latency = (measured[:n] - np.array(writes[:n], dtype=np.int64)) * 1e-9
    names = ['sink'] + DEPLOYMENTS[deployment]
    result = {
        'deployment': deployment, 'rate_hz': rate, 'seconds': round(wall, 1), 'sent': sent,
        'received': int(len(measured)), 'lost': int(lost), 'short_writes': writer.short_writes,
        **percentiles(latency if lost == 0 else np.array([])),
        'cpu_percent': {name: round(cpu[pid], 1) for name, pid in zip(names, pids)},
        'nodes_cpu_percent': round(sum(cpu[pid] for pid in pids[1:]), 1),
        'exit_codes': codes,
    }
    if soak_minutes:
        result['rss_mib_start'] = {name: round(rss0[pid], 1) for name, pid in zip(names, pids)}
        result['rss_mib_end'] = {name: round(rss1[pid], 1) for name, pid in zip(names, pids)}
    return result


def run_floor(rate: float, duration: float, work: pathlib.Path) -> dict:
    """Measure a bare Imu publish -> subscribe across two processes at rate Hz."""
    out = work / 'sink-floor.json'
    sink = Process(sink_argv('imu/data_raw', out), 'sink')
    publisher = None
    try:
        sink.wait_line('sink ready')
        publisher = Process([sys.executable, __file__, '--role', 'publisher',
                             '--rate', str(rate), '--duration', str(duration + WARMUP)],
                            'publisher')
        publisher.popen.wait(timeout=duration + 120.0)
        time.sleep(0.5)
    finally:
        if publisher is not None:
            publisher.stop()
        sink.stop()
    data = json.loads(out.read_text())
    stamps = np.array(data['stamps'], dtype=np.int64)
    arrivals = np.array(data['arrivals'], dtype=np.int64)
    measured = stamps >= stamps[0] + WARMUP * 1e9 if len(stamps) else stamps
    latency = (arrivals[measured] - stamps[measured]) * 1e-9
    expected = round(duration * rate)
    return {'rate_hz': rate, 'received': int(measured.sum()), 'expected': expected,
            **percentiles(latency)}


def batch_replay(samples: int = 3_600_000) -> dict:
    """Time a one-hour 1 kHz recording through every estimator's batch method."""
    rng = np.random.default_rng(1)
    t = 1000.0 + np.arange(samples) * 1e-3 + rng.uniform(0, 2e-5, samples)
    angle = 0.4 * np.sin(2 * np.pi * 0.2 * t)
    gyro = np.column_stack([0.4 * 2 * np.pi * 0.2 * np.cos(2 * np.pi * 0.2 * t),
                            np.zeros(samples), np.zeros(samples)])
    gyro += rng.normal(0, 0.002, gyro.shape)
    accel = np.column_stack([np.zeros(samples), 9.81 * np.sin(angle), 9.81 * np.cos(angle)])
    accel += rng.normal(0, 0.04, accel.shape)
    seconds = {}
    for estimator in (GyroIntegrator, AccelTilt, ComplementaryFilter, TiltKalman):
        start = time.perf_counter()
        estimator.batch(t, gyro, accel)
        seconds[estimator.__name__] = round(time.perf_counter() - start, 3)
    per_sample = ComplementaryFilter()
    start = time.perf_counter()
    for k in range(100_000):
        per_sample.update(t[k], gyro[k], accel[k])
    update_us = (time.perf_counter() - start) / 100_000 * 1e6
    return {'samples': samples, 'seconds': seconds, 'total_s': round(sum(seconds.values()), 3),
            'update_us_per_sample': round(update_us, 2)}


def role_sink(topic: str, out: pathlib.Path) -> None:
    """Record the CLOCK_MONOTONIC ns of every message on topic (and its stamp for Imu)."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import Imu
    from std_msgs.msg import Float64

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('bench_sink')
    arrivals: list[int] = []
    stamps: list[int] = []
    first = out.with_suffix('.first')
    first.unlink(missing_ok=True)
    if topic == 'imu/data_raw':
        def on_imu(msg) -> None:
            arrivals.append(time.monotonic_ns())
            stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        node.create_subscription(Imu, topic, on_imu,
                                 QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
    else:
        def on_tilt(msg) -> None:
            arrivals.append(time.monotonic_ns())
            if len(arrivals) == 1:
                first.touch()
        node.create_subscription(Float64, topic, on_tilt, QoSProfile(depth=1000))
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    executor = EventsExecutor()
    executor.add_node(node)
    print('sink ready', flush=True)
    while not stop.is_set():
        executor.spin_once(timeout_sec=0.1)
    out.write_text(json.dumps({'arrivals': arrivals, 'stamps': stamps}))
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()


def role_publisher(rate: float, duration: float) -> None:
    """Publish Imu on imu/data_raw at rate Hz, stamped with CLOCK_MONOTONIC at publish."""
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Imu

    rclpy.init()
    node = rclpy.create_node('bench_publisher')
    publisher = node.create_publisher(Imu, 'imu/data_raw', qos_profile_sensor_data)
    deadline = time.monotonic() + 30.0
    while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    msg = Imu()
    period = 1.0 / rate
    start = time.monotonic()
    for n in range(round(duration * rate)):
        delay = start + n * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        now = time.monotonic_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 1_000_000_000)
        publisher.publish(msg)
    node.destroy_node()
    rclpy.try_shutdown()


def fmt(value) -> str:
    """Format a table cell."""
    if isinstance(value, float):
        return 'n/a' if math.isnan(value) else f'{value:.2f}'
    if isinstance(value, dict):
        return ', '.join(f'{k} {v:g}' for k, v in value.items())
    return str(value)


def markdown(results: dict) -> str:
    """Return the results as markdown tables."""
    lines = []
    floor = results.get('floor')
    if floor:
        lines += ['Floor: bare `Imu` publish -> subscribe, two processes', '',
                  '| rate Hz | received | p50 ms | p99 ms | max ms |', '|---|---|---|---|---|',
                  f'| {floor["rate_hz"]:g} | {floor["received"]}/{floor["expected"]} | '
                  f'{fmt(floor["p50_ms"])} | {fmt(floor["p99_ms"])} | {fmt(floor["max_ms"])} |',
                  '']
    runs = results.get('runs', [])
    if runs:
        lines += ['Serial write -> `tilt/complementary` (binary frames)', '',
                  '| deployment | rate Hz | s | lost | p50 ms | p99 ms | max ms | '
                  'nodes CPU % | CPU % per process |', '|---|---|---|---|---|---|---|---|---|']
        for r in runs:
            lines.append(f'| {r["deployment"]} | {r["rate_hz"]:g} | {r["seconds"]} | '
                         f'{r["lost"]}/{r["sent"]} | {fmt(r["p50_ms"])} | {fmt(r["p99_ms"])} | '
                         f'{fmt(r["max_ms"])} | {r["nodes_cpu_percent"]} | '
                         f'{fmt(r["cpu_percent"])} |')
        lines.append('')
    for deployment, rate in results.get('max_rate_hz', {}).items():
        lines.append(f'Highest rate with no sample lost, {deployment}: {rate:g} Hz')
    replay = results.get('batch_replay')
    if replay:
        lines += ['', f'Batch replay of {replay["samples"]} samples: {replay["total_s"]} s '
                  f'({fmt(replay["seconds"])}); per-sample update '
                  f'{replay["update_us_per_sample"]} µs']
    for r in results.get('soak', []):
        lines += ['', f'Soak {r["deployment"]} {r["rate_hz"]:g} Hz for {r["seconds"]} s: '
                  f'lost {r["lost"]}/{r["sent"]}, p99 {fmt(r["p99_ms"])} ms, '
                  f'RSS MiB start {fmt(r["rss_mib_start"])}; end {fmt(r["rss_mib_end"])}']
    return '\n'.join(lines) + '\n'


def main() -> None:
    """Run the benchmark (or one of its helper roles) from the command line."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--role', choices=['bench', 'sink', 'publisher'], default='bench',
                        help=argparse.SUPPRESS)
    parser.add_argument('--topic', help=argparse.SUPPRESS)
    parser.add_argument('--out', default='out', help='directory for live.md/json (default out, '
                        'here)')
    parser.add_argument('--rate', type=float, default=1000.0, help=argparse.SUPPRESS)
    parser.add_argument('--duration', type=float, default=20.0,
                        help='seconds measured per rate and deployment (default 20)')
    parser.add_argument('--rates', default='100,500,1000', help='rates in Hz (binary frames)')
    parser.add_argument('--deployments', default='separate,pipeline')
    parser.add_argument('--max-rate', type=float, default=8000.0,
                        help='highest rate tried when searching the no-loss limit (0: skip)')
    parser.add_argument('--soak', type=float, default=0.0, metavar='MIN',
                        help='stream 1 kHz for MIN minutes and report RSS instead')
    args = parser.parse_args()
    if args.role == 'sink':
        role_sink(args.topic, pathlib.Path(args.out))
        return
    if args.role == 'publisher':
        role_publisher(args.rate, args.duration)
        return
    out = pathlib.Path(args.out).resolve()  # the children run in the checkout
    work = out / 'live-work'
    work.mkdir(parents=True, exist_ok=True)
    deployments = args.deployments.split(',')
    results: dict = {'machine': {'cores': os.cpu_count(), 'python': sys.version.split()[0],
                                 'load_average_at_start': os.getloadavg()}}
    if args.soak:
        results['soak'] = [run_chain(d, 1000.0, 0.0, work, args.soak) for d in deployments]
    else:
        results['floor'] = run_floor(1000.0, args.duration, work)
        print(markdown(results), flush=True)
        results['runs'] = []
        for deployment in deployments:
            for rate in map(float, args.rates.split(',')):
                results['runs'].append(run_chain(deployment, rate, args.duration, work))
                print(markdown({'runs': results['runs'][-1:]}), flush=True)
        results['max_rate_hz'] = {}
        for deployment in deployments if args.max_rate else ():
            best, rate = 0.0, 1000.0
            while rate <= args.max_rate:
                run = run_chain(deployment, rate, min(args.duration, 10.0), work)
                results['runs'].append(run)
                print(markdown({'runs': [run]}), flush=True)
                if run['lost'] or run['short_writes']:
                    break
                best, rate = rate, rate * 2
            results['max_rate_hz'][deployment] = best
        results['batch_replay'] = batch_replay()
    results['machine']['load_average_at_end'] = os.getloadavg()
    text = markdown(results) + ('\nLoad average (1, 5, 15 min) at start {} and end {}: other '
                                'work on the machine shares its cores.\n').format(
        *(', '.join(f'{x:.1f}' for x in results['machine'][key])
          for key in ('load_average_at_start', 'load_average_at_end')))
    print(text)
    (out / 'live.md').write_text(text)
    (out / 'live.json').write_text(json.dumps(results, indent=2))


if __name__ == '__main__':
    main()
