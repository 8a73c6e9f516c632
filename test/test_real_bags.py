"""Bags the real rosbag2 wrote (test/data): read whole, cut anywhere, reindexed, by our reader."""

import io
import pathlib
import random
import shutil
import sqlite3
import subprocess
import sys

from mcap.reader import make_reader
from minseg_tilt.analyze import InputError, parse_arguments, run
from minseg_tilt.bag_recovery import recover, RecoveryError, storage_files
import pytest
from rosbags.rosbag2 import Reader

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATA = ROOT / 'test' / 'data'
BAGS = ['rosbag2_talker_mcap', 'rosbag2_talker_sqlite3', 'rosbag2_multiple_files_mcap',
        'rosbag2_multiple_files_sqlite3']


def reference(path: pathlib.Path) -> list[tuple[str, int, bytes]]:
    """Return (topic, receive ns, bytes) of a storage file as its format's own reader gives."""
    if path.suffix == '.mcap':
        with path.open('rb') as stream:  # the mcap library's summary-indexed reader
            return [(channel.topic, message.log_time, message.data) for _, channel, message
                    in make_reader(stream).iter_messages(log_time_order=False)]
    # immutable: a reader of a WAL-mode database (talker.db3 is one) would create -shm and
    # -wal files beside it
    connection = sqlite3.connect(f'file:{path}?mode=ro&immutable=1', uri=True)
    try:
        return [(name, stamp, data) for name, stamp, data in connection.execute(
            'SELECT topics.name, messages.timestamp, messages.data FROM messages '
            'JOIN topics ON topics.id = messages.topic_id ORDER BY messages.id')]
    finally:
        connection.close()


def recovered(path: pathlib.Path) -> list[tuple[str, int, bytes]]:
    return [(m.topic.name, m.log_time_ns, m.data) for r in recover(path) for m in r.messages]


@pytest.mark.parametrize('name', BAGS)
def test_every_message_of_a_real_bag_is_read_in_its_stored_order(name):
    expected = [m for f in storage_files(DATA / name) for m in reference(f)]
    assert len(expected) in (20, 3177)
    assert recovered(DATA / name) == expected
    assert all(r.complete for r in recover(DATA / name))
    assert sorted(p.name for p in (DATA / name).iterdir()) == sorted(  # nothing written there
        [f.name for f in storage_files(DATA / name)]
        + (['metadata.yaml'] if 'talker' in name else []))


@pytest.mark.parametrize('name', ['rosbag2_talker_mcap', 'rosbag2_talker_sqlite3',
                                  'rosbag2_multiple_files_mcap'])
def test_a_real_bag_cut_anywhere_reads_a_growing_prefix(tmp_path, name):
    source = storage_files(DATA / name)[0]
    content = source.read_bytes()
    expected = reference(source)
    offsets = sorted(set(range(0, len(content), 97))
                     | set(random.Random(3).sample(range(len(content)), 60)))
    previous = 0
    for offset in offsets:
        cut = tmp_path / f'cut{source.suffix}'
        cut.write_bytes(content[:offset])
        try:
            got = recovered(cut)
        except RecoveryError:
            assert previous == 0, f'cut at {offset} lost every message after {previous}'
            continue
        assert got == expected[:len(got)], f'cut at {offset}'
        assert len(got) >= previous
        previous = len(got)
    assert previous >= len(expected) - 1


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_real_split_bag_without_metadata_is_reindexed_into_one_rosbags_reads(
        tmp_path, storage):
    bag = tmp_path / 'multiple_files'
    shutil.copytree(DATA / f'rosbag2_multiple_files_{storage}', bag)
    expected = recovered(bag)
    result = subprocess.run([sys.executable, '-m', 'minseg_tilt.reindex', str(bag)], cwd=ROOT,
                            capture_output=True, text=True, timeout=60.0)
    assert result.returncode == 0, result.stderr
    with Reader(bag) as reader:
        assert reader.message_count == 3177
        assert [(c.topic, t, bytes(d)) for c, t, d in reader.messages()] == expected


def test_analyze_reads_a_real_bag_folder_without_metadata(tmp_path, capsys):
    with pytest.raises(InputError, match='no /imu/data_raw topic to replay; the bag has '
                       r'/chatter \(std_msgs/msg/String\)'):
        run(parse_arguments([str(DATA / 'rosbag2_multiple_files_mcap'), '--no-plots',
                             '--out', str(tmp_path / 'o')]), io.StringIO())
    assert not (tmp_path / 'o').exists()
    (line,) = capsys.readouterr().err.splitlines()
    assert 'incomplete bag without metadata.yaml: recovered 3177 messages' in line


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_analyze_reads_the_storage_when_rosbags_yields_fewer_messages_than_listed(
        tmp_path, capsys, storage):
    bag = DATA / f'rosbag2_talker_{storage}'
    with pytest.raises(InputError, match='/topic is a std_msgs/msg/String, not a sensor_msgs'):
        run(parse_arguments([str(bag), '--imu-topic', '/topic', '--no-plots', '--out',
                             str(tmp_path / 'o')]), io.StringIO())
    assert not (tmp_path / 'o').exists()
    (line,) = capsys.readouterr().err.splitlines()
    assert 'rosbags read 0 of the 10 messages the bag lists' in line
    assert 'recovered 20 messages' in line
