"""
``record``: write topics to a rosbag2 (mcap or sqlite3) where ``ros2 bag`` is missing.

Subscribes to the named topics as soon as a publisher of each appears, takes the messages
serialized (CDR, as they came off the wire) and writes them with the ``rosbags`` library:
the topic type, its RIHS01 type hash and message definition, and the publishers' QoS go
into the bag's metadata, so ``ros2 bag info``, ``ros2 bag play`` and any rosbag2 reader
accept it. Stamps are the receive times, as ``ros2 bag record`` writes them. A progress
line shows the messages per topic and the bag's size; Ctrl-C or SIGTERM closes the bag
cleanly.
"""

import argparse
import datetime
import importlib
import pathlib
import queue
import signal
import sys
import threading
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

DEFAULT_TOPICS = ('imu/data_raw', 'tilt/gyro', 'tilt/accel', 'tilt/complementary',
                  'tilt/kalman', 'tilt/truth')
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
BAG_VERSION = 8  # the rosbag2 metadata version of ROS 2 Jazzy
DISCOVERY_PERIOD = 0.2  # s between looks for publishers of the topics not yet subscribed
PROGRESS_PERIOD = 0.5  # s between progress lines
SUBSCRIPTION_DEPTH = 1000


def message_class(type_name: str):
    """Return the Python class of a ROS type name such as ``sensor_msgs/msg/Imu``."""
    package, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


def _qos_time(duration) -> QosTime:
    nanoseconds = duration.nanoseconds
    return QosTime(sec=nanoseconds // 1_000_000_000, nsec=nanoseconds % 1_000_000_000)


def bag_qos(profile: QoSProfile) -> Qos:
    """Return an rclpy QoS profile (a publisher's, from the graph) as rosbags metadata."""
    return Qos(history=QosHistory(int(profile.history)), depth=profile.depth,
               reliability=QosReliability(int(profile.reliability)),
               durability=QosDurability(int(profile.durability)),
               deadline=_qos_time(profile.deadline), lifespan=_qos_time(profile.lifespan),
               liveliness=QosLiveliness(int(profile.liveliness)),
               liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def subscription_qos(offered: list[QoSProfile]) -> QoSProfile:
    """
    Return a QoS that matches every offered profile, as ``ros2 bag record`` adapts.

    Reliable only when every publisher is reliable (a best-effort publisher cannot serve
    a reliable reader); transient local only when every publisher is.
    """
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=SUBSCRIPTION_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class BagWriter:
    """
    A rosbag2 being written, one connection per topic, by a thread of its own.

    Every storage call happens on that thread (sqlite3 connections belong to the thread that
    made them), so any thread may add topics and write; ``close`` drains what is queued,
    finishes the storage file and writes metadata.yaml.
    """

    def __init__(self, path: str | pathlib.Path, storage: str = 'mcap') -> None:
        self.path = pathlib.Path(path)
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=STORAGES[storage])
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.data_bytes = 0  # serialized message bytes written
        self.error: BaseException | None = None
        self.closed = False
        opened = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(opened,), name='bag-writer',
                                        daemon=True)
        self._thread.start()
        opened.wait()
        if self.error is not None:
            raise self.error

    def _run(self, opened: threading.Event) -> None:
        try:
            self._writer.open()
        except Exception as error:  # noqa: BLE001 - reported to the constructor's caller
            self.error = error
            opened.set()
            return
        opened.set()
        while True:
            job = self._queue.get()
            if job is None:
                break
            if self.error is None:
                try:
                    job()
                except Exception as error:  # noqa: BLE001 - kept; close() raises it
                    self.error = error
        self._writer.close()

    def add_topic(self, topic: str, type_name: str, type_hash: str = '',
                  offered: list[Qos] = ()) -> None:
        """Add a topic (full name) of ``type_name``; ``type_hash`` is its RIHS01 hash."""
        msgdef, _ = self._typestore.generate_msgdef(type_name, ros_version=2)
        digest = type_hash or self._typestore.hash_rihs01(type_name)

        def add() -> None:
            self._connections[topic] = self._writer.add_connection(
                topic, type_name, msgdef=msgdef, rihs01=digest,
                offered_qos_profiles=list(offered))
        self.counts[topic] = 0
        self._queue.put(add)

    def write(self, topic: str, stamp_ns: int, data: bytes) -> None:
        """Queue one serialized message received at ``stamp_ns`` (ns since the epoch)."""
        if self.closed:
            return

        def write() -> None:
            self._writer.write(self._connections[topic], stamp_ns, data)
            self.counts[topic] += 1
            self.data_bytes += len(data)
        self._queue.put(write)

    def close(self) -> None:
        """Write what is queued, finish the storage and metadata; later writes are dropped."""
        if not self.closed:
            self.closed = True
            self._queue.put(None)
            self._thread.join()
        if self.error is not None:
            raise self.error


class RecordNode(Node):
    """Subscribe (raw) to each topic once it has a publisher and write it to a BagWriter."""

    def __init__(self, bag: BagWriter, topics=DEFAULT_TOPICS, **kwargs) -> None:
        super().__init__('record', **kwargs)
        self.bag = bag
        self.pending = [self.resolve_topic_name(topic) for topic in topics]
        self.problems: list[str] = []
        self.create_timer(DISCOVERY_PERIOD, self.discover)
        self.discover()

    def discover(self) -> None:
        """Subscribe to every pending topic that has publishers now."""
        for topic in list(self.pending):
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            self.pending.remove(topic)
            type_name = publishers[0].topic_type
            try:
                msg_type = message_class(type_name)
                self.bag.add_topic(topic, type_name, str(publishers[0].topic_type_hash),
                                   [bag_qos(p.qos_profile) for p in publishers])
            except (ImportError, AttributeError, ValueError, KeyError) as error:
                self.problems.append(f'{topic}: cannot record type {type_name}: {error}')
                self.get_logger().error(self.problems[-1])
                continue
            qos = subscription_qos([p.qos_profile for p in publishers])
            self.create_subscription(msg_type, topic, self._writer_for(topic), qos, raw=True)

    def _writer_for(self, topic: str):
        def write(data: bytes) -> None:
            self.bag.write(topic, self.get_clock().now().nanoseconds, data)
        return write


def progress_line(bag: BagWriter, elapsed: float) -> str:
    """Return the one-line progress: time (s), message data written (MiB), count per topic."""
    counts = ', '.join(f'{topic} {count}' for topic, count in bag.counts.items()) or 'waiting'
    return f'{elapsed:7.1f} s  {bag.data_bytes / 2 ** 20:7.2f} MiB  {counts}'


def disk_size(path: pathlib.Path) -> int:
    """Return the bytes of the files in a bag folder."""
    return sum(f.stat().st_size for f in path.iterdir() if f.is_file())


def default_bag_name() -> str:
    """Return a bag folder name from the current time, like ros2 bag's rosbag2_<date>."""
    return datetime.datetime.now().strftime('minseg_tilt_%Y_%m_%d-%H_%M_%S')


def parse_arguments(args: list[str]) -> argparse.Namespace:
    """Return the command line options (ROS arguments removed)."""
    parser = argparse.ArgumentParser(
        prog='record', description='Record topics to a rosbag2 (mcap or sqlite3).')
    parser.add_argument('topics', nargs='*', default=list(DEFAULT_TOPICS),
                        help='topics to record (default: ' + ' '.join(DEFAULT_TOPICS) + ')')
    parser.add_argument('--output', '-o', default='', help='bag folder to create (default '
                        'minseg_tilt_<date>-<time>); must not exist')
    parser.add_argument('--storage', '-s', choices=tuple(STORAGES), default='mcap',
                        help='storage format (default mcap)')
    parser.add_argument('--duration', '-d', type=float, default=0.0,
                        help='stop after this many seconds (default: until Ctrl-C)')
    parser.add_argument('--quiet', '-q', action='store_true', help='no progress line')
    return parser.parse_args(args)


def main(args: list[str] | None = None) -> None:
    """Record until Ctrl-C, SIGTERM or ``--duration``; close the bag cleanly."""
    argv = ['record', *(sys.argv[1:] if args is None else args)]
    options = parse_arguments(remove_ros_args(argv)[1:])
    path = pathlib.Path(options.output or default_bag_name())
    if path.exists():
        print(f'record: {path} exists already; choose another --output', file=sys.stderr)
        sys.exit(2)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    bag = BagWriter(path, options.storage)
    node = RecordNode(bag, options.topics)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print(f'record: writing {path} ({options.storage}); Ctrl-C to stop', file=sys.stderr)
    start = last = time.monotonic()
    try:
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            if options.duration and now - start >= options.duration:
                break
            if not options.quiet and now - last >= PROGRESS_PERIOD:
                print('\r' + progress_line(bag, now - start), end='', file=sys.stderr,
                      flush=True)
                last = now
    finally:
        bag.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    summary = progress_line(bag, time.monotonic() - start).strip()
    print(f'\rrecord: closed {path} ({disk_size(path) / 2 ** 20:.2f} MiB on disk): {summary}',
          file=sys.stderr)
    if node.pending:
        print('record: no publisher seen for ' + ', '.join(node.pending), file=sys.stderr)
    for problem in node.problems:
        print(f'record: {problem}', file=sys.stderr)
    sys.exit(0)


if __name__ == '__main__':
    main()
