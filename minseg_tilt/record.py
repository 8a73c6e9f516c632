"""
``record``: write topics to a rosbag2 (mcap or sqlite3) where ``ros2 bag`` is missing.

Subscribes to the named topics as soon as a publisher of each appears, takes the messages
serialized (CDR, as they came off the wire) and writes them with the ``rosbags`` library:
the topic type, its RIHS01 type hash and message definition, and the publishers' QoS go
into the bag's metadata, so ``ros2 bag info``, ``ros2 bag play`` and any rosbag2 reader
accept it. Stamps are the receive times, as ``ros2 bag record`` writes them. A progress
line shows the messages per topic and the bag's size; Ctrl-C or SIGTERM closes the bag
cleanly.

Crash safety: every ``--flush-period`` seconds (default 1 s) what was received goes to the
disk and is fsync'ed: the MCAP chunk in progress is closed and written (a chunk stands
alone, so a file cut after it keeps it), the sqlite3 transaction is committed (rollback
journal, synchronous=FULL). A kill at any instant, or a power loss, so loses at most the
messages of the last period; ``analyze`` reads such a bag as it is and ``reindex`` gives it
its summary and metadata.yaml back. A write error (disk full, file size limit) ends the
recording with one line naming the bag and what it kept.
"""

import argparse
import datetime
import importlib
import importlib.metadata
import operator
import os
import pathlib
import queue
import signal
import statistics
import sys
import threading
import time
from typing import Iterable

from minseg_tilt.bag_format import BAG_VERSION, STORAGES
from minseg_tilt.spin import command_arguments, init_ros
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import Writer, WriterError
from rosbags.typesys import get_typestore, Stores

DEFAULT_TOPICS = ('imu/data_raw', 'tilt/gyro', 'tilt/accel', 'tilt/complementary',
                  'tilt/kalman', 'tilt/truth')
DEFAULT_FLUSH_PERIOD = 1.0  # s between flushes to the disk
# A message is flushed at most this share of the period after it was received; the rest of
# the period is left for its time in DDS before the recorder got it and for the flush's own
# write and fsync, both of which grow on a loaded machine.
FLUSH_SHARE = 0.5
DISCOVERY_PERIOD = 0.2  # s between looks for publishers of the topics not yet subscribed
PROGRESS_PERIOD = 0.5  # s between progress lines
SUBSCRIPTION_DEPTH = 1000
# what _flush uses of the rosbags storage writer (no public flush in rosbags 0.11.9)
FLUSH_INTERNALS = {'mcap': ('chunk.bio', 'close_chunk', 'bio'), 'sqlite3': ('conn',)}
_FLUSH = object()  # the writer thread's own job: flush now


def message_class(type_name: str) -> type:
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


class BagWriteError(Exception):
    """Writing the bag failed; the message names the bag, the error and what was kept."""


class BagWriter:
    """
    A rosbag2 being written, one connection per topic, by a thread of its own.

    Every storage call happens on that thread (sqlite3 connections belong to the thread that
    made them), so any thread may add topics and write. With ``flush_period`` > 0 s, a
    message is meant to be on disk (written and fsync'ed) ``flush_period`` s after it was
    published: its flush starts ``FLUSH_SHARE`` of the period after ``write`` was called, the
    rest is left for its delivery and the flush itself; 0 flushes only at ``close``.
    ``close`` drains what is queued, finishes the storage file and writes metadata.yaml.
    """

    def __init__(self, path: str | pathlib.Path, storage: str = 'mcap',
                 flush_period: float = DEFAULT_FLUSH_PERIOD) -> None:
        self.path = pathlib.Path(path)
        self.storage = storage
        self.flush_period = flush_period
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=STORAGES[storage])
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.data_bytes = 0  # serialized message bytes written
        self.kept = 0  # messages on disk at the last flush
        self.kept_span_ns: tuple[int, int] | None = None  # their first and last stamp
        self.flushes: list[float] = []  # s each flush took (write + fsync)
        self.error: BaseException | None = None
        self.closed = False
        self._written = 0
        self._span_ns: tuple[int, int] | None = None
        self._oldest_unflushed = 0.0  # monotonic s at which the oldest unflushed write came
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
            self._check_flush_internals()
            if self.storage == 'sqlite3':
                self._writer.storage.conn.execute('PRAGMA synchronous = FULL')
            _fsync_folder(self.path)
        except Exception as error:  # noqa: BLE001 - reported to the constructor's caller
            self.error = error
            opened.set()
            return
        opened.set()
        try:
            self._serve()
        except Exception as error:  # noqa: BLE001 - kept; close() raises it
            self.error = error
        if self.error is None:
            try:
                self._writer.close()
            except Exception as error:  # noqa: BLE001 - kept; close() raises it
                self.error = error
        if self.error is not None:
            try:
                self._writer.abort()
            except Exception:  # noqa: BLE001, S110 - the first error is the one reported
                pass

    def _check_flush_internals(self) -> None:
        """Raise BagWriteError when the rosbags storage lacks what ``_flush`` relies on."""
        missing = []
        for name in FLUSH_INTERNALS[self.storage]:
            try:
                operator.attrgetter(name)(self._writer.storage)
            except AttributeError:
                missing.append(name)
        if missing:
            raise BagWriteError(
                f'cannot flush {self.path}: this rosbags '
                f'{importlib.metadata.version("rosbags")} storage writer has no '
                f'{", ".join(missing)}; install the rosbags of requirements.txt')

    def _serve(self) -> None:
        """Run the queued jobs and the timed flushes until ``close`` (writer thread)."""
        deadline = None  # monotonic s by which the unflushed messages must be on disk
        while True:
            remaining = None if deadline is None else deadline - time.monotonic()
            job = _FLUSH
            if remaining is None or remaining > 0:
                try:
                    job = self._queue.get(timeout=remaining)
                except queue.Empty:
                    pass
            if job is None:
                return
            if self.error is not None:
                continue
            try:
                if job is _FLUSH:
                    self._flush()
                else:
                    job()
            except Exception as error:  # noqa: BLE001 - kept; close() raises it
                self.error, deadline = error, None  # drain the queue until close
                continue
            if job is _FLUSH:
                deadline = None
            elif deadline is None and self.flush_period > 0 and self._written > self.kept:
                deadline = self._oldest_unflushed + FLUSH_SHARE * self.flush_period

    def flush_soon(self) -> None:
        """Queue a flush (write and fsync) of everything queued before it; any thread."""
        self._queue.put(_FLUSH)

    def _flush(self) -> None:
        """Write what was received to the storage file and fsync it (writer thread)."""
        started = time.monotonic()
        storage = self._writer.storage
        # rosbags 0.11.9 has no flush of its own: close the MCAP chunk in progress and
        # sync the file, or commit the sqlite3 transaction (synchronous=FULL syncs it)
        if self.storage == 'mcap':
            if storage.chunk.bio.tell():
                storage.close_chunk()
            storage.bio.flush()
            os.fsync(storage.bio.fileno())
        else:
            storage.conn.commit()
        self.kept, self.kept_span_ns = self._written, self._span_ns
        self.flushes.append(time.monotonic() - started)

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
        came = time.monotonic()

        def write() -> None:
            self._writer.write(self._connections[topic], stamp_ns, data)
            if self._written == self.kept:
                self._oldest_unflushed = came
            self.counts[topic] += 1
            self.data_bytes += len(data)
            self._written += 1
            first = stamp_ns if self._span_ns is None else self._span_ns[0]
            self._span_ns = (first, stamp_ns)
        self._queue.put(write)

    def close(self) -> None:
        """
        Write what is queued, finish the storage and metadata; later writes are dropped.

        Raise BagWriteError when a write failed: the bag then holds what the last flush
        kept, readable by ``analyze`` and ``reindex``.
        """
        if not self.closed:
            self.closed = True
            self._queue.put(None)
            self._thread.join()
        if self.error is not None:
            raise BagWriteError(f'cannot write {self.path}: {_reason(self.error)}; '
                                f'{self.kept_text()}') from self.error

    def kept_text(self) -> str:
        """Return what the last flush put on disk, for the user."""
        if not self.path.is_dir():
            return 'the bag folder was removed while recording: nothing kept'
        if not self.kept:
            return 'no message was on disk yet'
        first, last = self.kept_span_ns
        return (f'kept {self.kept} messages over {(last - first) / 1e9:.2f} s, readable as '
                f'they are (analyze {self.path}; reindex {self.path} to close the bag)')


def _reason(error: BaseException) -> str:
    if isinstance(error, OSError) and error.strerror:
        return error.strerror
    return f'{type(error).__name__}: {error}'


def _fsync_folder(path: pathlib.Path) -> None:
    """Make the bag folder's new entries durable (the storage file's name survives a crash)."""
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


class RecordNode(Node):
    """Subscribe (raw) to each topic once it has a publisher and write it to a BagWriter."""

    def __init__(self, bag: BagWriter, topics: Iterable[str] = DEFAULT_TOPICS,
                 **kwargs) -> None:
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
    parser.add_argument('--flush-period', type=float, default=DEFAULT_FLUSH_PERIOD,
                        metavar='S', help='seconds between flushes to the disk (fsync); a '
                        'crash or power loss loses at most the last period (default '
                        f'{DEFAULT_FLUSH_PERIOD:g}; 0: only when the bag closes)')
    parser.add_argument('--quiet', '-q', action='store_true', help='no progress line')
    options = parser.parse_args(args)
    if not 0.0 <= options.flush_period < float('inf'):
        parser.error(f'--flush-period must be 0 or more seconds, not {options.flush_period}')
    if not 0.0 <= options.duration < float('inf'):
        parser.error(f'--duration must be 0 (until Ctrl-C) or more seconds, not '
                     f'{options.duration}')
    return options


def main(args: list[str] | None = None) -> None:
    """Record until Ctrl-C, SIGTERM or ``--duration``; close the bag cleanly."""
    argv = ['record', *(sys.argv[1:] if args is None else args)]
    options = parse_arguments(command_arguments(argv, 'record')[1:])
    path = pathlib.Path(options.output or default_bag_name())
    if path.exists():
        print(f'record: {path} exists already; choose another --output', file=sys.stderr)
        sys.exit(2)
    init_ros(argv, 'record')
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    # past a file size limit a write fails with EFBIG (reported) instead of killing us
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    try:
        bag = BagWriter(path, options.storage, options.flush_period)
    except (OSError, WriterError) as error:
        print(f'record: cannot create {path}: {_reason(error)}', file=sys.stderr)
        sys.exit(1)
    except BagWriteError as error:
        print(f'record: {error}', file=sys.stderr)
        sys.exit(1)
    node = RecordNode(bag, options.topics)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print(f'record: writing {path} ({options.storage}); Ctrl-C to stop', file=sys.stderr)
    start = last = time.monotonic()
    failure = None
    try:
        while not stop.is_set() and rclpy.ok() and bag.error is None:
            executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            if options.duration and now - start >= options.duration:
                break
            if not options.quiet and now - last >= PROGRESS_PERIOD:
                print('\r' + progress_line(bag, now - start), end='', file=sys.stderr,
                      flush=True)
                last = now
    finally:
        try:
            bag.close()
        except BagWriteError as error:
            failure = error
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    if failure is not None:
        print(f'\rrecord: {failure}', file=sys.stderr)
        sys.exit(1)
    summary = progress_line(bag, time.monotonic() - start).strip()
    flushes = (f'; {len(bag.flushes)} flushes, median {statistics.median(bag.flushes) * 1e3:.1f}'
               f' ms, longest {max(bag.flushes) * 1e3:.1f} ms' if bag.flushes else '')
    print(f'\rrecord: closed {path} ({disk_size(path) / 2 ** 20:.2f} MiB on disk): {summary}'
          f'{flushes}', file=sys.stderr)
    if node.pending:
        print('record: no publisher seen for ' + ', '.join(node.pending), file=sys.stderr)
    for problem in node.problems:
        print(f'record: {problem}', file=sys.stderr)
    sys.exit(0)


if __name__ == '__main__':
    main()
