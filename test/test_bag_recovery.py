"""Bags a crash or a cut left: every complete message read back, byte for byte, none invented."""

import io
import json
import pathlib
import random
import signal
import sqlite3
import subprocess
import sys

from mcap.reader import make_reader
from minseg_tilt.analyze import InputError, main, parse_arguments, run
from minseg_tilt.bag_recovery import recover, RecoveryError
from minseg_tilt.core.stamps import unusable_stamps
from minseg_tilt.record import BagWriter
import numpy as np
import pytest
from rosbags.typesys import get_typestore, Stores

ROOT = pathlib.Path(__file__).resolve().parents[1]
STORAGE_SUFFIX = {'mcap': '.mcap', 'sqlite3': '.db3'}
START_NS = 1_700_000_000_000_000_000  # receive time of the first message (ns since the epoch)
PERIOD_NS = 1_000_000  # 1 kHz
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def imu_bytes(k: int, stamp_s: float | None = None) -> bytes:
    """
    Return the CDR of Imu message k, stamped ``stamp_s`` (default: its receive time).

    Serialized with rosbags, whose CDR padding is zero: rclpy's serialize_message leaves
    the padding bytes as they were in memory, so two calls need not give the same bytes.
    """
    t = (START_NS + k * PERIOD_NS) / 1e9 if stamp_s is None else stamp_s
    types = TYPESTORE.types
    vector = types['geometry_msgs/msg/Vector3']
    msg = types['sensor_msgs/msg/Imu'](
        header=types['std_msgs/msg/Header'](
            stamp=types['builtin_interfaces/msg/Time'](sec=int(t),
                                                       nanosec=round((t - int(t)) * 1e9)),
            frame_id='imu_link'),
        orientation=types['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.zeros(9),
        angular_velocity=vector(x=0.2 * np.sin(0.01 * k), y=0.0, z=0.0),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=vector(x=0.0, y=0.0, z=9.81 + 1e-4 * (k % 7)),
        linear_acceleration_covariance=np.zeros(9))
    return bytes(TYPESTORE.serialize_cdr(msg, 'sensor_msgs/msg/Imu'))


def write_session(path: pathlib.Path, storage: str, count: int, flush_every: int = 0,
                  stamp=None) -> list[bytes]:
    """Write ``count`` Imu messages, flushing after every ``flush_every``; return their CDR."""
    bag = BagWriter(path, storage, flush_period=0.0)
    bag.add_topic('/imu/data_raw', 'sensor_msgs/msg/Imu')
    sent = []
    for k in range(count):
        sent.append(imu_bytes(k, None if stamp is None else stamp(k)))
        bag.write('/imu/data_raw', START_NS + k * PERIOD_NS, sent[-1])
        if flush_every and (k + 1) % flush_every == 0:
            bag.flush_soon()
    bag.close()
    return sent


def storage_file(bag: pathlib.Path, storage: str) -> pathlib.Path:
    return next(bag.glob('*' + STORAGE_SUFFIX[storage]))


def recovered_data(path: pathlib.Path) -> list[bytes]:
    return [m.data for r in recover(path) for m in r.messages]


def cut_offsets(path: pathlib.Path, storage: str, seed: int) -> list[int]:
    """Return every chunk (or, for sqlite3, every 8th page) boundary and 40 seeded offsets."""
    size = path.stat().st_size
    if storage == 'mcap':
        with path.open('rb') as stream:
            chunks = make_reader(stream).get_summary().chunk_indexes
        boundaries = {b for c in chunks for b in (
            c.chunk_start_offset, c.chunk_start_offset + c.chunk_length,
            c.chunk_start_offset + c.chunk_length + c.message_index_length)}
    else:
        boundaries = set(range(0, size, 8 * 4096))
    sampled = random.Random(seed).sample(range(1, size), 40)
    return sorted(boundaries | set(sampled) | {size - 1})


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_bag_cut_anywhere_reads_a_growing_prefix_of_what_was_written(tmp_path, storage):
    sent = write_session(tmp_path / 'bag', storage, 3000, flush_every=250)
    whole = storage_file(tmp_path / 'bag', storage)
    content = whole.read_bytes()
    assert recovered_data(whole) == sent
    previous = 0
    for offset in cut_offsets(whole, storage, seed=9):
        cut = tmp_path / f'cut{STORAGE_SUFFIX[storage]}'
        cut.write_bytes(content[:offset])
        try:
            got = recovered_data(cut)
        except RecoveryError as error:
            assert previous == 0, f'cut at {offset}: {error} after {previous} messages'
            assert 'no complete message' in str(error) or 'database' in str(error)
            continue
        assert got == sent[:len(got)], f'cut at {offset}: not a prefix of what was written'
        assert len(got) >= previous, f'cut at {offset}: {len(got)} < {previous}'
        previous = len(got)
    assert previous > 0.9 * len(sent)


def test_every_complete_mcap_chunk_before_a_cut_is_kept(tmp_path):
    sent = write_session(tmp_path / 'bag', 'mcap', 2000, flush_every=100)
    whole = storage_file(tmp_path / 'bag', 'mcap')
    with whole.open('rb') as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    assert len(chunks) >= 20
    content = whole.read_bytes()
    for k, chunk in enumerate(chunks):
        end = chunk.chunk_start_offset + chunk.chunk_length
        for offset in (end, end - 1):  # the chunk whole, then cut by one byte
            (tmp_path / 'cut.mcap').write_bytes(content[:offset])
            expected = 100 * (k + 1) if offset == end else 100 * k
            if expected == 0:
                with pytest.raises(RecoveryError):
                    recover(tmp_path / 'cut.mcap')
                continue
            (recovery,) = recover(tmp_path / 'cut.mcap')
            assert [m.data for m in recovery.messages] == sent[:expected]
            assert not recovery.complete and 'byte' in recovery.damage


def analyse(capsys, *args: str) -> tuple[int, str, str]:
    """Run analyze; return its exit code, report (JSON) and what it said on stderr."""
    out = io.StringIO()
    try:
        code = run(parse_arguments([*args, '--no-plots', '--json']), out)
    except InputError as error:  # what main prints as its one line before exit code 1
        print(f'analyze: {error}', file=sys.stderr)
        code = 1
    return code, out.getvalue(), capsys.readouterr().err


def test_a_folder_without_metadata_is_read_with_one_warning(tmp_path, capsys):
    write_session(tmp_path / 'bag', 'mcap', 500)
    (tmp_path / 'bag' / 'metadata.yaml').unlink()
    code, out, err = analyse(capsys, str(tmp_path / 'bag'), '--out', str(tmp_path / 'out'))
    assert code == 0
    assert json.loads(out)['samples'] == 500
    (line,) = err.splitlines()
    assert 'incomplete bag without metadata.yaml: recovered 500 messages' in line
    assert '(0.499 s)' in line


def test_an_mcap_cut_mid_chunk_is_analysed_with_the_damage_named(tmp_path, capsys):
    write_session(tmp_path / 'bag', 'mcap', 1000, flush_every=100)
    whole = storage_file(tmp_path / 'bag', 'mcap')
    content = whole.read_bytes()
    whole.write_bytes(content[:int(len(content) * 0.6)])
    code, out, err = analyse(capsys, str(whole), '--out', str(tmp_path / 'out'))
    assert code == 0
    samples = json.loads(out)['samples']
    assert 400 <= samples <= 600 and samples % 100 == 0
    (line,) = err.splitlines()
    assert f'recovered {samples} messages' in line and 'damage starts at byte' in line


KILLED_WRITER = """
import os, signal, sys, time
sys.path[:0] = [sys.argv[1], sys.argv[1] + '/test']
from test_bag_recovery import imu_bytes, START_NS, PERIOD_NS
from minseg_tilt.record import BagWriter
bag = BagWriter(sys.argv[2], 'sqlite3', flush_period=0.0)
bag.add_topic('/imu/data_raw', 'sensor_msgs/msg/Imu')
for k in range(int(sys.argv[3]) + int(sys.argv[4])):
    if k == int(sys.argv[3]):
        bag.flush_soon()
        while bag.kept < k:  # the first part is on disk
            time.sleep(0.01)
    bag.write('/imu/data_raw', START_NS + k * PERIOD_NS, imu_bytes(k))
while sum(bag.counts.values()) < k + 1:  # the rest is written, not committed
    time.sleep(0.001)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_db3_whose_last_transaction_never_committed_keeps_the_committed_ones(
        tmp_path, capsys):
    bag = tmp_path / 'bag'
    # 20000 Imu messages overflow SQLite's page cache, so the open transaction reaches
    # bag.db3 itself and only the journal can undo it
    process = subprocess.run(
        [sys.executable, '-c', KILLED_WRITER, str(ROOT), str(bag), '300', '20000'],
        timeout=60.0)
    assert process.returncode == -signal.SIGKILL
    assert (bag / 'bag.db3-journal').exists() and not (bag / 'metadata.yaml').exists()
    journal = (bag / 'bag.db3-journal').read_bytes()
    (recovery,) = recover(bag)
    assert [m.data for m in recovery.messages] == [imu_bytes(k) for k in range(300)]
    assert 'rolled back with bag.db3-journal' in recovery.damage
    assert (bag / 'bag.db3-journal').read_bytes() == journal  # the user's files untouched
    code, out, err = analyse(capsys, str(bag), '--out', str(tmp_path / 'out'))
    assert code == 0 and json.loads(out)['samples'] == 300
    assert 'recovered 300 messages' in err and 'rolled back' in err
    code, out, err = analyse(capsys, str(bag / 'bag.db3'), '--out', str(tmp_path / 'out'))
    assert code == 0 and json.loads(out)['samples'] == 300
    assert 'an incomplete bag (its SQLite -journal or -wal beside it)' in err


@pytest.mark.parametrize('content,reason', [
    (b'', 'is empty'),
    (b'\x89MCAP0\r\n\x01\x30', 'no complete message'),
    (b'hello, not a bag at all\n', 'neither an MCAP nor an SQLite file'),
])
def test_a_file_with_nothing_to_recover_is_refused_in_one_line(tmp_path, content, reason):
    (tmp_path / 'x.mcap').write_bytes(content)
    with pytest.raises(RecoveryError, match=reason):
        recover(tmp_path / 'x.mcap')


def test_analyze_refuses_an_mcap_cut_before_its_first_chunk(tmp_path, capsys):
    write_session(tmp_path / 'bag', 'mcap', 300)
    whole = storage_file(tmp_path / 'bag', 'mcap')
    whole.write_bytes(whole.read_bytes()[:200])
    code, out, err = analyse(capsys, str(tmp_path / 'bag'), '--out', str(tmp_path / 'out'))
    assert code == 1 and out == ''
    (line,) = err.splitlines()
    assert 'truncated or corrupt and no complete message to recover' in line


@pytest.mark.parametrize('stamps,reason', [
    (np.zeros(5), 'every stamp is 0'),
    (np.full(5, 12.5), 'every stamp is 12.5 s'),
    (np.array([1.0, 2.0, 1.5, 3.0, 2.9]), 'they run backwards 2 times'),
    (np.array([1.0, 1.0, 1.001, 1.002]), ''),
    (np.array([3.0]), ''),
])
def test_unusable_stamps_are_named(stamps, reason):
    assert unusable_stamps(stamps) == reason


def test_a_bag_stamped_all_zero_is_timed_by_its_receive_times(tmp_path, capsys):
    write_session(tmp_path / 'bag', 'sqlite3', 2000, stamp=lambda k: 0.0)
    code, out, err = analyse(capsys, str(tmp_path / 'bag'), '--out', str(tmp_path / 'out'))
    assert code == 0
    assert json.loads(out)['duration_s'] == pytest.approx(1.999, abs=1e-6)
    (line,) = err.splitlines()
    assert 'header stamps are unusable (every stamp is 0); using the receive times' in line


def test_the_recorder_killed_between_flushes_leaves_an_mcap_analyze_reads(tmp_path, capsys):
    bag = tmp_path / 'bag'
    script = KILLED_WRITER.replace("'sqlite3'", "'mcap'")
    process = subprocess.run([sys.executable, '-c', script, str(ROOT), str(bag), '700', '150'],
                             timeout=60.0)
    assert process.returncode == -signal.SIGKILL
    (recovery,) = recover(bag)
    assert [m.data for m in recovery.messages] == [imu_bytes(k) for k in range(700)]
    assert 'without its summary and footer' in recovery.damage


WAL_WRITER = """
import os, signal, sqlite3, sys
sys.path[:0] = [sys.argv[1], sys.argv[1] + '/test']
from test_bag_recovery import imu_bytes, START_NS, PERIOD_NS
db = sqlite3.connect(sys.argv[2])
db.execute('PRAGMA journal_mode = WAL')  # rosbag2's 'resilient' storage preset
db.executescript('''
CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
    serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
    timestamp INTEGER NOT NULL, data BLOB NOT NULL);
INSERT INTO topics VALUES (1, '/imu/data_raw', 'sensor_msgs/msg/Imu', 'cdr', '');
''')
for k in range(int(sys.argv[3]) + int(sys.argv[4])):
    if k == int(sys.argv[3]):
        db.commit()
    db.execute('INSERT INTO messages (topic_id, timestamp, data) VALUES (1, ?, ?)',
               (START_NS + k * PERIOD_NS, imu_bytes(k)))
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_killed_wal_mode_db3_keeps_its_committed_messages(tmp_path):
    bag = tmp_path / 'bag'
    bag.mkdir()
    process = subprocess.run([sys.executable, '-c', WAL_WRITER, str(ROOT), str(bag / 'bag.db3'),
                              '400', '100'], timeout=60.0)
    assert process.returncode == -signal.SIGKILL
    assert (bag / 'bag.db3-wal').exists()
    wal = (bag / 'bag.db3-wal').read_bytes()
    (recovery,) = recover(bag)
    assert [m.data for m in recovery.messages] == [imu_bytes(k) for k in range(400)]
    assert (bag / 'bag.db3-wal').read_bytes() == wal  # replayed on a copy only


@pytest.mark.parametrize('name', ['run#1.db3', 'run?x=1.db3', 'a%20b.db3'])
@pytest.mark.parametrize('cut', [0, 10])
def test_a_db3_named_with_uri_characters_is_read_without_creating_other_files(
        tmp_path, name, cut):
    write_session(tmp_path / 'bag', 'sqlite3', 300)
    folder = tmp_path / 'x#y?'  # the folder too: the copy of a cut file keeps its name
    folder.mkdir()
    content = storage_file(tmp_path / 'bag', 'sqlite3').read_bytes()
    (folder / name).write_bytes(content[:len(content) - cut])
    (recovery,) = recover(folder / name)
    assert [m.data for m in recovery.messages] == [imu_bytes(k) for k in range(300)][
        :len(recovery.messages)] and recovery.count > 0
    assert sorted(p.name for p in folder.iterdir()) == [name]
    assert sorted(p.name for p in tmp_path.iterdir()) == ['bag', 'x#y?']


def damage_messages_root(db3: pathlib.Path) -> None:
    """Overwrite the root page of a .db3's messages table with garbage."""
    connection = sqlite3.connect(db3.as_uri() + '?mode=ro', uri=True)
    try:
        (root,) = connection.execute(
            "SELECT rootpage FROM sqlite_master WHERE name = 'messages'").fetchone()
        (page_size,) = connection.execute('PRAGMA page_size').fetchone()
    finally:
        connection.close()
    with db3.open('r+b') as stream:
        stream.seek((root - 1) * page_size)
        stream.write(b'\xa5' * page_size)


def test_a_db3_whose_first_messages_page_is_damaged_is_refused_in_one_line(tmp_path):
    write_session(tmp_path / 'bag', 'sqlite3', 2000)
    damage_messages_root(storage_file(tmp_path / 'bag', 'sqlite3'))
    with pytest.raises(RecoveryError, match='unreadable after message 0'):
        recover(tmp_path / 'bag')
    result = subprocess.run([sys.executable, '-m', 'minseg_tilt.analyze', str(tmp_path / 'bag'),
                             '--out', str(tmp_path / 'out'), '--no-plots'], cwd=ROOT,
                            capture_output=True, text=True, timeout=60.0)
    assert result.returncode == 1 and result.stdout == ''
    (line,) = result.stderr.splitlines()
    assert 'truncated or corrupt' in line and 'unreadable after message 0' in line


def test_analyze_names_an_output_folder_it_cannot_create_in_one_line(tmp_path, capsys):
    write_session(tmp_path / 'bag', 'mcap', 500)
    (tmp_path / 'file').write_text('')
    with pytest.raises(SystemExit) as stop:
        main([str(tmp_path / 'bag'), '--out', str(tmp_path / 'file' / 'out'), '--no-plots'])
    assert stop.value.code == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert line == f'analyze: {tmp_path / "file" / "out"}: Not a directory'
