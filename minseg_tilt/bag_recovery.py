"""
Read every complete message of a rosbag2 that a crash, a cut or a lost metadata.yaml left.

No rclpy here: the storage files are read as bytes. An ``.mcap`` is read record by record
from its start with the ``mcap`` package's stream reader (``rosbags`` needs the footer and
summary, which a killed recorder never writes); reading stops at the first record that is
cut or does not parse, so a chunk counts only when all of it is on disk. A ``.db3`` is read
with the standard library's sqlite3: with its ``-journal`` or ``-wal`` beside it, a copy of
the three is opened, so SQLite rolls back the transaction that never committed (or replays
the committed WAL frames) without touching the user's files; then the ``messages`` rows are
read in insertion order until the first page that is missing or malformed.

Nothing is invented or reordered: each message is the stored bytes, in file order, once.
"""

import dataclasses
import datetime
import pathlib
import shutil
import sqlite3
import tempfile
from typing import BinaryIO, Callable

from mcap.exceptions import McapError, RecordLengthLimitExceeded
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import breakup_chunk, StreamReader

STORAGE_SUFFIXES = ('.mcap', '.db3')
SQLITE_MAGIC = b'SQLite format 3\x00'
MCAP_MAGIC = b'\x89MCAP0\r\n'
SIDE_FILES = ('-journal', '-wal')  # SQLite's rollback journal and write-ahead log


class RecoveryError(Exception):
    """Nothing can be recovered; the message says why in one line."""


@dataclasses.dataclass(frozen=True)
class Topic:
    """A recorded topic, as its storage file describes it."""

    name: str
    msgtype: str
    serialization_format: str = 'cdr'
    offered_qos_profiles: str = ''  # rosbag2's YAML text, '' when the file has none
    type_hash: str = ''             # RIHS01 type description hash, '' when the file has none
    msgdef: str = ''                # message definition text, '' when the file has none
    msgdef_encoding: str = 'ros2msg'


@dataclasses.dataclass(frozen=True)
class BagMessage:
    """One stored message: its topic, receive time (ns since the epoch) and CDR bytes."""

    topic: Topic
    log_time_ns: int
    data: bytes


@dataclasses.dataclass
class Recovery:
    """What was read from one storage file, and whether (and where) it is damaged."""

    storage_file: pathlib.Path
    storage: str  # 'mcap' or 'sqlite3'
    topics: list[Topic]
    messages: list[BagMessage]  # of the topics asked for, in stored order
    complete: bool  # the file was closed cleanly and read to its end
    damage: str = ''  # where the damage starts, '' when complete
    count: int = 0  # complete messages read, of every topic
    span_ns: tuple[int, int] | None = None  # their first and last receive time


class _Collector:
    """The messages read so far: every one counted, those of the wanted topics kept."""

    def __init__(self, keep: Callable[[Topic], bool] | None) -> None:
        self.keep = keep
        self.messages: list[BagMessage] = []
        self.count = 0
        self.span_ns: tuple[int, int] | None = None

    def add(self, topic: Topic, log_time_ns: int, data: bytes) -> None:
        self.count += 1
        first, last = self.span_ns or (log_time_ns, log_time_ns)
        self.span_ns = (min(first, log_time_ns), max(last, log_time_ns))
        if self.keep is None or self.keep(topic):
            self.messages.append(BagMessage(topic, log_time_ns, bytes(data)))


def _utc(ns: int) -> str:
    moment = datetime.datetime.fromtimestamp(ns / 1e9, tz=datetime.timezone.utc)
    return moment.strftime('%Y-%m-%d %H:%M:%S.%f')[:-3] + ' UTC'


def describe(recoveries: list['Recovery']) -> str:
    """Return one line: messages recovered, their time span and where each damage starts."""
    spans = [r.span_ns for r in recoveries if r.span_ns]
    parts = [f'recovered {sum(r.count for r in recoveries)} messages']
    if spans:
        first = min(s[0] for s in spans)
        last = max(s[1] for s in spans)
        parts.append(f'{_utc(first)} to {_utc(last)} ({(last - first) / 1e9:.3f} s)')
    damages = [f'{r.storage_file.name}: {r.damage}' for r in recoveries if r.damage]
    return ', '.join(parts) + ('; ' + '; '.join(damages) if damages else '')


def storage_files(folder: pathlib.Path) -> list[pathlib.Path]:
    """Return the .mcap and .db3 files of a bag folder, in name order (split bags: _0, _1)."""
    return sorted((f for f in folder.iterdir() if f.is_file() and f.suffix in STORAGE_SUFFIXES),
                  key=lambda f: (len(f.name), f.name))


def recover(path: pathlib.Path, keep: Callable[[Topic], bool] | None = None
            ) -> list[Recovery]:
    """
    Return what every storage file of ``path`` (a bag folder, or one .mcap/.db3) holds.

    Only the messages of the topics ``keep`` accepts (default: all) are kept in memory;
    every message is counted. Raise RecoveryError when there is no storage file, no file
    is a bag, or no message survives.
    """
    files = storage_files(path) if path.is_dir() else [path]
    if not files:
        raise RecoveryError('no .mcap or .db3 file in the folder')
    recoveries = []
    for storage_file in files:
        if storage_file.suffix == '.db3' or _starts_with(storage_file, SQLITE_MAGIC):
            recoveries.append(recover_sqlite3(storage_file, keep))
        else:
            recoveries.append(recover_mcap(storage_file, keep))
    if not any(r.count for r in recoveries):
        reasons = '; '.join(f'{r.storage_file.name}: {r.damage or "no messages"}'
                            for r in recoveries)
        raise RecoveryError(f'no complete message to recover ({reasons})')
    return recoveries


def _starts_with(path: pathlib.Path, magic: bytes) -> bool:
    with path.open('rb') as stream:
        return stream.read(len(magic)) == magic


class _CutFile(Exception):
    """The file ends inside a record."""


class _StrictReader:
    """A binary file whose reads return all the bytes asked for or raise _CutFile."""

    def __init__(self, stream: BinaryIO) -> None:
        self._stream = stream
        self.position = 0

    def read(self, size: int = -1) -> bytes:
        data = self._stream.read(size)
        if size >= 0 and len(data) < size:
            raise _CutFile()
        self.position += len(data)
        return data


def recover_mcap(path: pathlib.Path, keep: Callable[[Topic], bool] | None = None
                 ) -> Recovery:
    """
    Return the messages of every complete record of an .mcap, cut or not.

    Chunks are verified against their CRC when the writer stored one. Raise
    RecoveryError when the file is not an MCAP.
    """
    size = path.stat().st_size
    with path.open('rb') as stream:
        if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise RecoveryError(f'{path.name} is neither an MCAP nor an SQLite file' if size
                                else f'{path.name} is empty')
        stream.seek(0)
        strict = _StrictReader(stream)
        reader = StreamReader(strict, emit_chunks=True, validate_crcs=True,
                              record_size_limit=size)
        schemas: dict[int, Schema] = {}
        topics: dict[int, Topic] = {}
        collected = _Collector(keep)
        good_end = len(MCAP_MAGIC)  # bytes known to be whole records
        complete, damage = False, ''
        try:
            for record in reader.records:
                # a chunk counts whole or not at all: its records go in once all parsed
                inner = (breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk)
                         else [record])
                new_schemas, new_topics, new_messages = dict(schemas), dict(topics), []
                for item in inner:
                    if isinstance(item, Schema):
                        new_schemas[item.id] = item
                    elif isinstance(item, Channel):
                        new_topics.setdefault(item.id, _mcap_topic(item, new_schemas))
                    elif isinstance(item, Message):
                        if item.channel_id not in new_topics:
                            raise McapError(f'a message of unknown channel {item.channel_id}')
                        new_messages.append((new_topics[item.channel_id], item.log_time,
                                             item.data))
                schemas, topics = new_schemas, new_topics
                for message in new_messages:
                    collected.add(*message)
                good_end = strict.position
                complete = isinstance(record, Footer)
        except (_CutFile, RecordLengthLimitExceeded):  # a record longer than the file is cut
            if complete:  # the footer was read; its closing magic is cut
                complete, damage = False, f'the closing magic after byte {good_end} is cut'
            elif good_end == size:
                damage = f'ends at byte {size} without its summary and footer'
            else:
                damage = f'damage starts at byte {good_end} of {size} (a record cut short)'
        except Exception as error:  # noqa: BLE001 - any failure to parse damaged bytes
            if complete:  # the footer was read; only the closing magic is wrong
                complete, good_end = False, size
            damage = (f'damage starts at byte {good_end} of {size} '
                      f'({type(error).__name__}: {error})')
    return Recovery(path, 'mcap', list(topics.values()), collected.messages, complete, damage,
                    collected.count, collected.span_ns)


def _mcap_topic(channel: Channel, schemas: dict[int, Schema]) -> Topic:
    schema = schemas.get(channel.schema_id)
    return Topic(name=channel.topic, msgtype=schema.name if schema else '',
                 serialization_format=channel.message_encoding,
                 offered_qos_profiles=channel.metadata.get('offered_qos_profiles', ''),
                 type_hash=channel.metadata.get('topic_type_hash', ''),
                 msgdef=schema.data.decode() if schema else '',
                 msgdef_encoding=schema.encoding if schema else 'ros2msg')


def recover_sqlite3(path: pathlib.Path, keep: Callable[[Topic], bool] | None = None
                    ) -> Recovery:
    """
    Return the committed messages of a .db3, read in insertion order up to any damage.

    A ``-journal`` or ``-wal`` next to it is applied to a private copy. Raise
    RecoveryError when the file is not a rosbag2 database.
    """
    if not _starts_with(path, SQLITE_MAGIC):
        raise RecoveryError(f'{path.name} is not an SQLite database (no SQLite header)')
    sides = [s for s in SIDE_FILES if pending(path, s)]
    size = path.stat().st_size
    whole = size - size % _page_size(path)
    with tempfile.TemporaryDirectory(prefix='bag_recovery_') as folder:
        if sides or whole != size:
            # a private copy of the whole pages only: a page cut short would read as
            # zero-filled, its first rows as garbage
            database = pathlib.Path(folder) / path.name
            with path.open('rb') as source, database.open('wb') as copy:
                shutil.copyfileobj(_Limited(source, whole), copy)
            for side in sides:
                shutil.copyfile(path.with_name(path.name + side),
                                database.with_name(database.name + side))
            uri = database.as_uri()
        else:
            database = path
            uri = path.absolute().as_uri() + '?mode=ro&immutable=1'
        try:
            # as_uri escapes a '#' or '?' of the path, which would end the file name
            connection = sqlite3.connect(uri, uri=True)
        except sqlite3.Error as error:
            raise RecoveryError(f'{path.name}: the database cannot be opened ({error})'
                                ) from None
        try:
            # a cut file holds fewer pages than its header says: read what is there
            connection.execute('PRAGMA writable_schema = ON')
            return _read_sqlite3(connection, path, database, sides, _Collector(keep))
        finally:
            connection.close()


def pending(database: pathlib.Path, side: str) -> bool:
    """Return whether SQLite's ``side`` file ('-journal', '-wal') of a .db3 holds anything."""
    side_file = database.with_name(database.name + side)
    return side_file.is_file() and side_file.stat().st_size > 0


def _page_size(path: pathlib.Path) -> int:
    with path.open('rb') as stream:
        header = stream.read(18)
    size = int.from_bytes(header[16:18], 'big') if len(header) == 18 else 0
    return 65536 if size == 1 else size or 4096


class _Limited:
    """The first ``limit`` bytes of a binary file, for shutil.copyfileobj."""

    def __init__(self, stream: BinaryIO, limit: int) -> None:
        self._stream, self._left = stream, limit

    def read(self, size: int = -1) -> bytes:
        data = self._stream.read(self._left if size < 0 else min(size, self._left))
        self._left -= len(data)
        return data


def _read_sqlite3(connection: sqlite3.Connection, path: pathlib.Path,
                  database: pathlib.Path, sides: list[str], collected: _Collector
                  ) -> Recovery:
    connection.row_factory = sqlite3.Row
    try:
        tables = {row[0] for row in connection.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table'")}
    except sqlite3.DatabaseError as error:
        raise RecoveryError(f'{path.name}: the database cannot be opened ({error})') from None
    if not {'topics', 'messages'} <= tables:
        raise RecoveryError(f'{path.name} is an SQLite database but not a rosbag2 '
                            '(no topics and messages tables)')
    notes = []
    rolled_back = [s for s in sides if not database.with_name(database.name + s).exists()]
    if '-journal' in rolled_back:
        notes.append(f'the transaction after the last commit was rolled back with '
                     f'{path.name}-journal')
    definitions = {}
    try:
        if 'message_definitions' in tables:
            for row in connection.execute('SELECT * FROM message_definitions'):
                definitions[row['topic_type']] = (row['encoded_message_definition'],
                                                  row['encoding'])
        topics = {}
        for row in connection.execute('SELECT * FROM topics'):
            columns = row.keys()
            msgdef, encoding = definitions.get(row['type'], ('', 'ros2msg'))
            topics[row['id']] = Topic(
                name=row['name'], msgtype=row['type'],
                serialization_format=row['serialization_format'],
                offered_qos_profiles=(row['offered_qos_profiles']
                                      if 'offered_qos_profiles' in columns else ''),
                type_hash=(row['type_description_hash']
                           if 'type_description_hash' in columns else ''),
                msgdef=msgdef, msgdef_encoding=encoding)
    except sqlite3.DatabaseError as error:
        raise RecoveryError(f'{path.name}: the topics cannot be read ({error})') from None
    cursor = None
    damaged = ''
    while not damaged:
        try:
            if cursor is None:  # execute reads the first row: a damaged first page fails
                cursor = connection.execute(
                    'SELECT topic_id, timestamp, data FROM messages ORDER BY id')
            row = cursor.fetchone()  # one by one: a failing batch would lose its good rows
        except sqlite3.DatabaseError as error:
            damaged = f'unreadable after message {collected.count} ({error})'
            break
        if row is None:
            break
        topic_id, timestamp, data = row
        if topic_id not in topics or not isinstance(timestamp, int) or not isinstance(
                data, bytes):
            damaged = f'message {collected.count + 1} is malformed (topic id {topic_id})'
        else:
            collected.add(topics[topic_id], timestamp, data)
    if damaged:
        notes.append(damaged)
    complete = not notes
    return Recovery(path, 'sqlite3', list(topics.values()), collected.messages, complete,
                    '; '.join(notes), collected.count, collected.span_ns)
