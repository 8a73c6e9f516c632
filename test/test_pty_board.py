"""The pseudo-terminal stand-in board, read through pyserial as the driver reads it."""

import os
import time

from minseg_tilt.pty_board import PtyBoard
import pytest
import serial


def _read_exactly(port: serial.Serial, size: int) -> bytes:
    data = b''
    while len(data) < size:
        chunk = port.read(size - len(data))
        if not chunk:
            break
        data += chunk
    return data


@pytest.fixture
def link(tmp_path):
    return str(tmp_path / 'ttyMINSEG')


def test_reader_receives_what_the_board_writes():
    with PtyBoard() as board, serial.Serial(board.path, timeout=2.0) as port:
        payload = bytes(range(256)) * 4
        assert board.write(payload) == len(payload)
        assert _read_exactly(port, len(payload)) == payload


def test_link_points_to_the_device_and_reads_the_same(link):
    with PtyBoard(link=link) as board:
        assert os.path.realpath(link) == os.path.realpath(board.path)
        with serial.Serial(link, timeout=2.0) as port:
            board.write(b'\xa5\x5a\x01 raw bytes\r\n')
            assert _read_exactly(port, 15) == b'\xa5\x5a\x01 raw bytes\r\n'


def test_board_does_not_echo_or_translate_what_it_writes():
    with PtyBoard() as board:
        board.write(b'line\r\n\x03\x04')
        with serial.Serial(board.path, timeout=0.2) as port:
            assert board.read() == b''
            board.write(b'\r\n\x03')
            assert _read_exactly(port, 3) == b'\r\n\x03'
            assert board.read() == b''


def test_write_without_a_reader_drops_what_does_not_fit():
    with PtyBoard() as board:
        total = sum(board.write(b'x' * 1024) for _ in range(256))
        assert 0 < total < 256 * 1024
        assert board.write(b'more') == 0


def test_host_writes_reach_the_board():
    with PtyBoard() as board, serial.Serial(board.path, timeout=1.0) as port:
        port.write(b'reset\n')
        port.flush()
        received = b''
        deadline = time.monotonic() + 5.0
        while not received.endswith(b'\n') and time.monotonic() < deadline:
            received += board.read()
            time.sleep(0.01)
        assert received == b'reset\n'


def test_unplug_gives_the_reader_an_error_or_end_of_file(link):
    board = PtyBoard(link=link)
    port = serial.Serial(link, timeout=1.0)
    try:
        board.write(b'ok')
        assert _read_exactly(port, 2) == b'ok'
        board.unplug()
        assert not board.plugged
        assert not os.path.lexists(link)
        assert board.write(b'lost') == 0
        try:
            data = port.read(10)
        except serial.SerialException:
            data = b''
        assert data == b''
    finally:
        port.close()
        board.close()


def test_replug_on_the_same_link_works(link):
    board = PtyBoard(link=link)
    try:
        board.unplug()
        board.replug()
        assert board.plugged
        assert os.path.realpath(link) == os.path.realpath(board.path)
        with serial.Serial(link, timeout=2.0) as port:
            board.write(b'back')
            assert _read_exactly(port, 4) == b'back'
    finally:
        board.close()
    assert not os.path.lexists(link)


def test_replug_while_plugged_replaces_the_link_atomically(link):
    with PtyBoard(link=link) as board:
        old_port = serial.Serial(link, timeout=0.5)
        board.replug()
        assert os.path.realpath(link) == os.path.realpath(board.path)
        with pytest.raises(serial.SerialException):
            old_port.read(1)
        old_port.close()
        with serial.Serial(link, timeout=2.0) as port:
            board.write(b'new')
            assert _read_exactly(port, 3) == b'new'


def test_close_twice_is_harmless(link):
    board = PtyBoard(link=link)
    board.close()
    board.close()
    assert not os.path.lexists(link)


def test_close_leaves_a_link_that_was_repointed_elsewhere(link, tmp_path):
    board = PtyBoard(link=link)
    other = tmp_path / 'other'
    other.write_text('')
    os.unlink(link)
    os.symlink(other, link)
    board.close()
    assert os.readlink(link) == str(other)


def open_descriptors() -> set[str]:
    return set(os.listdir('/proc/self/fd'))


@pytest.mark.parametrize('where, reason', [('missing/ttyMINSEG', 'No such file or directory'),
                                           ('a_folder', 'Is a directory')])
def test_a_link_that_cannot_be_made_is_refused_naming_it_and_leaves_nothing(
        tmp_path, where, reason):
    (tmp_path / 'a_folder').mkdir()
    before, listing = open_descriptors(), sorted(os.listdir(tmp_path))
    link = str(tmp_path / where)
    with pytest.raises(ValueError, match=f'link {link}: {reason}'):
        PtyBoard(link=link)
    assert open_descriptors() == before
    assert sorted(os.listdir(tmp_path)) == listing and os.listdir(tmp_path / 'a_folder') == []
