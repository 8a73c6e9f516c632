"""
Benchmark of crash-safe recording: the cost of flushing at 1 kHz, next to not flushing.

Run with ``./run bench recording [--duration S] [--rate HZ] [--out DIR]``. For each storage
(mcap, sqlite3) and flush period (0: only when the bag closes, as the recorder was before
crash safety; 1 s, the default), a publisher process streams reliable ``Imu`` messages at
``--rate`` for ``--duration`` s to ``record`` in a process of its own. Reported, all measured
in this run: messages published, in the bag and lost; the recorder's CPU (% of one core,
from /proc) while the stream runs and its resident memory at the end; the receive latency
(the recorder's receive stamp minus the publish time the publisher put in header.stamp:
p50, p99, max); the flushes (count, median and longest write + fsync, from record's closing
line). The table is printed and written to DIR/recording.md and recording.json (default
``out``, in the directory the command is typed in).
"""

import argparse
import json
import os
import pathlib
import re
import sys
import time

from live import cpu_seconds, percentiles, Process, rss_mib
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIGS = [('mcap', 0.0), ('mcap', 1.0), ('sqlite3', 0.0), ('sqlite3', 1.0)]
FLUSHES = re.compile(r'(\d+) flushes, median ([\d.]+) ms, longest ([\d.]+) ms')


def role_publisher(rate: float, duration: float) -> None:
    """Publish reliable Imu at rate Hz, header.stamp = the publish time; print the count."""
    import rclpy
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import Imu

    rclpy.init()
    node = rclpy.create_node('bench_recording_publisher')
    publisher = node.create_publisher(Imu, 'imu/data_raw', QoSProfile(depth=1000))
    deadline = time.monotonic() + 30.0
    while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    msg = Imu()
    msg.header.frame_id = 'imu_link'
    period = 1.0 / rate
    start = time.monotonic()
    count = round(duration * rate)
    for n in range(count):
        delay = start + n * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
        msg.angular_velocity.x = float(n)
        publisher.publish(msg)
    time.sleep(1.0)  # let the reliable writer deliver what is in flight
    print(f'published {count}', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def bag_latency(bag: pathlib.Path) -> tuple[int, np.ndarray]:
    """Return the Imu messages of a closed bag and their receive minus publish times (s)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores

    latency = []
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for connection, received_ns, raw in reader.messages():
            stamp = reader.deserialize(raw, connection.msgtype).header.stamp
            latency.append(received_ns - (stamp.sec * 1_000_000_000 + stamp.nanosec))
    return len(latency), np.array(latency, dtype=float) * 1e-9


def run_config(storage: str, flush_period: float, rate: float, duration: float,
               work: pathlib.Path) -> dict:
    """Record one stream with one storage and flush period; return its figures."""
    bag = work / f'bag_{storage}_{flush_period:g}'
    recorder = Process([sys.executable, '-m', 'minseg_tilt.record', '-o', str(bag),
                        '--storage', storage, '--flush-period', str(flush_period), '--quiet',
                        'imu/data_raw'], f'record {storage} {flush_period:g}')
    recorder.wait_line('writing')
    publisher = Process([sys.executable, __file__, '--role', 'publisher', '--rate', str(rate),
                         '--duration', str(duration)], 'publisher')
    cpu_start, wall_start = cpu_seconds(recorder.popen.pid), time.monotonic()
    publisher.wait_line('published', timeout=duration + 60.0)
    cpu = (cpu_seconds(recorder.popen.pid) - cpu_start) / (time.monotonic() - wall_start)
    rss = rss_mib(recorder.popen.pid)
    publisher.stop()
    code = recorder.stop()
    published = int(next(line for line in publisher.lines if 'published' in line).split()[1])
    closing = ''.join(recorder.lines)
    if code != 0 or 'closed' not in closing:
        raise RuntimeError(f'record {storage} {flush_period:g} failed:\n{closing}')
    recorded, latency = bag_latency(bag)
    flushes = FLUSHES.search(closing)
    return {'storage': storage, 'flush_period_s': flush_period, 'published': published,
            'recorded': recorded, 'lost': published - recorded, 'cpu_percent': 100.0 * cpu,
            'rss_mib': rss, 'latency': percentiles(latency),
            'flushes': int(flushes[1]) if flushes else 0,
            'flush_median_ms': float(flushes[2]) if flushes else float('nan'),
            'flush_max_ms': float(flushes[3]) if flushes else float('nan'),
            'bag_mib': sum(f.stat().st_size for f in bag.iterdir()) / 2 ** 20}


def markdown(results: list[dict], rate: float, duration: float) -> str:
    """Return the results as a markdown table."""
    lines = [f'{rate:g} Hz for {duration:g} s, {os.cpu_count()} cores, load average at the end '
             + ' '.join(f'{x:.2f}' for x in os.getloadavg()), '',
             '| storage | flush period | published | recorded | lost | record CPU % | RSS MiB '
             '| latency p50 / p99 / max ms | flushes | flush median / max ms | bag MiB |',
             '| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |']
    for r in results:
        period = 'at close only' if r['flush_period_s'] == 0 else f'{r["flush_period_s"]:g} s'
        lat = r['latency']
        flush = ('-' if not r['flushes'] else
                 f'{r["flush_median_ms"]:.1f} / {r["flush_max_ms"]:.1f}')
        lines.append(f'| {r["storage"]} | {period} | {r["published"]} | {r["recorded"]} | '
                     f'{r["lost"]} | {r["cpu_percent"]:.1f} | {r["rss_mib"]:.1f} | '
                     f'{lat["p50_ms"]:.2f} / {lat["p99_ms"]:.2f} / {lat["max_ms"]:.2f} | '
                     f'{r["flushes"]} | {flush} | {r["bag_mib"]:.2f} |')
    return '\n'.join(lines)


def main() -> None:
    """Run every configuration; print and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--role', choices=['bench', 'publisher'], default='bench',
                        help=argparse.SUPPRESS)
    parser.add_argument('--rate', type=float, default=1000.0, help='Hz (default 1000)')
    parser.add_argument('--duration', type=float, default=60.0,
                        help='seconds streamed per configuration (default 60)')
    parser.add_argument('--out', default='out', help='directory for recording.md/json '
                        '(default out, here)')
    args = parser.parse_args()
    if args.role == 'publisher':
        role_publisher(args.rate, args.duration)
        return
    out = pathlib.Path(args.out).resolve()  # the children run in the checkout
    work = out / 'recording-work'
    work.mkdir(parents=True, exist_ok=True)
    for old in work.glob('bag_*'):
        for f in old.iterdir():
            f.unlink()
        old.rmdir()
    results = []
    try:
        for storage, flush_period in CONFIGS:
            print(f'recording: {storage}, flush period {flush_period:g} s, {args.rate:g} Hz '
                  f'for {args.duration:g} s ...', file=sys.stderr, flush=True)
            results.append(run_config(storage, flush_period, args.rate, args.duration, work))
    except KeyboardInterrupt:
        print('recording: interrupted; the configurations done so far:', file=sys.stderr)
    table = markdown(results, args.rate, args.duration)
    print(table)
    (out / 'recording.md').write_text(table + '\n')
    (out / 'recording.json').write_text(json.dumps(results, indent=2) + '\n')
    print(f'wrote {out / "recording.md"}, {out / "recording.json"}')


if __name__ == '__main__':
    main()
