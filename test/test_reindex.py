"""``reindex``: a bag a crash left gets its summary and metadata.yaml back, readable by rosbags."""

import io
import pathlib
import signal
import subprocess
import sys

from minseg_tilt.analyze import parse_arguments, run
from minseg_tilt.reindex import BACKUP
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from test_bag_recovery import (damage_messages_root, imu_bytes, KILLED_WRITER, START_NS,
                               storage_file, TYPESTORE, write_session)
import yaml

ROOT = pathlib.Path(__file__).resolve().parents[1]


def killed_bag(path: pathlib.Path, storage: str, flushed: int, unflushed: int) -> None:
    """Leave at ``path`` the bag of a writer killed with ``flushed`` messages on disk."""
    script = KILLED_WRITER.replace("'sqlite3'", repr(storage))
    process = subprocess.run([sys.executable, '-c', script, str(ROOT), str(path),
                              str(flushed), str(unflushed)], timeout=60.0)
    assert process.returncode == -signal.SIGKILL
    assert not (path / 'metadata.yaml').exists()


def reindex(*args: str, cwd: pathlib.Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'minseg_tilt.reindex', *args], cwd=cwd,
                          capture_output=True, text=True, timeout=60.0)


@pytest.mark.parametrize('storage,flushed,unflushed', [
    ('mcap', 700, 150), ('sqlite3', 300, 20000)])
def test_a_killed_bag_is_reindexed_into_one_rosbags_reads_whole(
        tmp_path, capsys, storage, flushed, unflushed):
    bag = tmp_path / 'bag'
    killed_bag(bag, storage, flushed, unflushed)
    result = reindex(str(bag))
    assert result.returncode == 0, result.stderr
    assert f'recovered {flushed} messages' in result.stdout and result.stderr == ''
    metadata = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert metadata['version'] == 9
    assert metadata['storage_identifier'] == storage
    assert metadata['message_count'] == flushed
    assert metadata['starting_time']['nanoseconds_since_epoch'] == START_NS
    (topic,) = metadata['topics_with_message_count']
    assert topic['topic_metadata']['type_description_hash'] == TYPESTORE.hash_rihs01(
        'sensor_msgs/msg/Imu')
    with Reader(bag) as reader:  # the summary and metadata, not a scan
        assert reader.message_count == flushed
        assert [c.topic for c in reader.connections] == ['/imu/data_raw']
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        assert [bytes(raw) for _, _, raw in reader.messages()] == [
            imu_bytes(k) for k in range(flushed)]
    originals = sorted(p.name for p in (bag / BACKUP).iterdir())
    assert originals == (['bag.mcap'] if storage == 'mcap'
                         else ['bag.db3', 'bag.db3-journal'])
    assert not (bag / 'bag.db3-journal').exists()
    out = io.StringIO()
    assert run(parse_arguments([str(bag), '--out', str(tmp_path / 'out'), '--no-plots']),
               out) == 0
    assert f'{flushed} samples' in out.getvalue()
    assert capsys.readouterr().err == ''  # read as a whole bag: no warning


def test_a_whole_bag_is_left_alone(tmp_path):
    write_session(tmp_path / 'bag', 'mcap', 50)
    before = (tmp_path / 'bag' / 'bag.mcap').read_bytes()
    result = reindex(str(tmp_path / 'bag'))
    assert result.returncode == 0 and 'already whole' in result.stdout
    assert (tmp_path / 'bag' / 'bag.mcap').read_bytes() == before
    assert not (tmp_path / 'bag' / BACKUP).exists()


def test_a_bag_with_nothing_to_recover_is_refused_in_one_line(tmp_path):
    (tmp_path / 'bag').mkdir()
    (tmp_path / 'bag' / 'bag.mcap').write_bytes(b'\x89MCAP0\r\n\x01')
    result = reindex(str(tmp_path / 'bag'))
    assert result.returncode == 1
    assert result.stderr.count('\n') == 1 and 'no complete message' in result.stderr
    assert sorted(p.name for p in (tmp_path / 'bag').iterdir()) == ['bag.mcap']
    result = reindex(str(tmp_path / 'bag' / 'bag.mcap'))
    assert result.returncode == 1 and f'reindex {tmp_path / "bag"}' in result.stderr


@pytest.mark.parametrize('given,inside', [('.', ''), ('..', 'sub')])
def test_the_folder_typed_as_dot_or_dot_dot_is_reindexed_under_its_own_name(
        tmp_path, given, inside):
    bag = tmp_path / 'bag'
    killed_bag(bag, 'mcap', 300, 10)
    (bag / inside).mkdir(exist_ok=True)
    result = reindex(given, cwd=bag / inside)
    assert result.returncode == 0, result.stderr
    assert f'{given}: wrote bag.mcap and metadata.yaml, recovered 300 messages' in result.stdout
    with Reader(bag) as reader:
        assert reader.message_count == 300


def test_a_folder_with_both_mcap_and_db3_storage_is_refused_in_one_line(tmp_path):
    bag = tmp_path / 'bag'
    bag.mkdir()
    for storage in ('mcap', 'sqlite3'):
        write_session(tmp_path / storage, storage, 50)
        source = storage_file(tmp_path / storage, storage)
        source.rename(bag / f'bag_{storage}{source.suffix}')
    before = sorted(p.name for p in bag.iterdir())
    result = reindex(str(bag))
    assert result.returncode == 1 and result.stdout == ''
    assert result.stderr == (f'reindex: {bag}: holds both .mcap and .db3 storage; a bag has '
                             'one format, move the files of the other away first\n')
    assert sorted(p.name for p in bag.iterdir()) == before


def test_a_db3_whose_first_messages_page_is_damaged_is_refused_in_one_line(tmp_path):
    write_session(tmp_path / 'bag', 'sqlite3', 2000)
    (tmp_path / 'bag' / 'metadata.yaml').unlink()
    damage_messages_root(storage_file(tmp_path / 'bag', 'sqlite3'))
    result = reindex(str(tmp_path / 'bag'))
    assert result.returncode == 1
    assert result.stderr.count('\n') == 1 and 'unreadable after message 0' in result.stderr


def test_reindex_loads_no_rclpy():
    result = subprocess.run(
        [sys.executable, '-c', 'import sys, minseg_tilt.reindex; print(sorted(m for m in '
         "sys.modules if m.split('.')[0] in ('rclpy', 'minseg_tilt')))"],
        cwd=ROOT, capture_output=True, text=True, timeout=60.0)
    assert result.stdout.split() == [
        "['minseg_tilt',", "'minseg_tilt.bag_format',", "'minseg_tilt.bag_recovery',",
        "'minseg_tilt.reindex']"]
