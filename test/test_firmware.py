"""The MinSeg firmware: its frame encoder against the Python parser, and its AVR build.

The host-side check (firmware/host_check/minseg_frame_check.c) compiles the very headers the
sketch includes with the machine's C compiler. The AVR build goes through firmware/build.sh,
which installs Debian's Arduino toolchain when it is missing; where that cannot be done the
build tests are skipped with the reason, never passed.
"""

import pathlib
import random
import re
import shutil
import struct
import subprocess

from minseg_tilt.core.protocol import crc16_ccitt_false, encode_frame, RawSample, StreamParser
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
FIRMWARE = ROOT / 'firmware'
SKETCH_DIR = FIRMWARE / 'minseg_imu_stream'
HOST_CHECK_SOURCE = FIRMWARE / 'host_check' / 'minseg_frame_check.c'
BUILD_SCRIPT = FIRMWARE / 'build.sh'
TOOLCHAIN_UNAVAILABLE = 3
BUILD_TIMEOUT_S = 1800
STRICT_WARNINGS = ['-Wall', '-Wextra', '-Wconversion', '-Wsign-conversion', '-Werror']

# serial-protocol.md, section 1: seq 42, t_us 1 000 000, lying flat, gyro bias 70 counts.
TEST_VECTOR = bytes.fromhex(
    'a5 5a 01 2a 00 40 42 0f 00 00 00 00 00 00 20 c0 f9 46 00 00 00 00 00 1b 76')
TEST_VECTOR_SAMPLE = RawSample(
    accel=(0, 0, 8192), gyro=(70, 0, 0), temp=-1600, seq=42, t_us=1_000_000)

# Consecutive frames across both wrap-arounds: seq 65535 -> 0 and t_us 2**32 - 1 -> 0.
WRAP_SAMPLES = (
    RawSample(accel=(10, -20, 8190), gyro=(71, -3, 2), temp=-1598, seq=65534, t_us=2**32 - 2),
    RawSample(accel=(11, -21, 8191), gyro=(72, -4, 3), temp=-1599, seq=65535, t_us=2**32 - 1),
    RawSample(accel=(12, -22, 8192), gyro=(73, -5, 4), temp=-1600, seq=0, t_us=0),
    RawSample(accel=(13, -23, 8193), gyro=(74, -6, 5), temp=-1601, seq=1, t_us=1),
)

SAMPLES = (
    TEST_VECTOR_SAMPLE,
    # every field at an int16 extreme, both ways round: gyro saturated on all axes
    RawSample(accel=(-32768, 32767, -32768), gyro=(32767, -32768, 32767), temp=32767,
              seq=1000, t_us=2_000_000),
    RawSample(accel=(32767, -32768, 32767), gyro=(-32768, 32767, -32768), temp=-32768,
              seq=1001, t_us=2_001_000),
    # around the sign boundary, one axis saturated
    RawSample(accel=(-1, 1, 0), gyro=(0, -1, 32767), temp=0, seq=1002, t_us=2_002_000),
    RawSample(accel=(-256, 255, 256), gyro=(-255, 128, -129), temp=1, seq=1003,
              t_us=0x12345678),
) + WRAP_SAMPLES


def _counts(sample: RawSample) -> tuple[int, ...]:
    """Return ax ay az temp gx gy gz: the MPU-6050's register order."""
    return (*sample.accel, sample.temp, *sample.gyro)


def _run_check(program: pathlib.Path, mode: str, data: bytes) -> subprocess.CompletedProcess:
    return subprocess.run([str(program), mode], input=data, capture_output=True, timeout=60)


def _frames(output: bytes) -> list[bytes]:
    return [bytes.fromhex(line) for line in output.decode('ascii').splitlines()]


def _encode_counts(program: pathlib.Path, samples) -> list[bytes]:
    lines = ''.join(
        ' '.join(str(v) for v in (s.seq, s.t_us, *_counts(s))) + '\n' for s in samples)
    result = _run_check(program, 'counts', lines.encode('ascii'))
    assert result.returncode == 0, result.stderr.decode()
    return _frames(result.stdout)


def _decode(frames: list[bytes], chunk: int = 7) -> tuple[list[RawSample], StreamParser]:
    """Feed the frames to a binary StreamParser in chunks of a few bytes, as a port reads."""
    stream = b''.join(frames)
    parser = StreamParser('binary')
    decoded = []
    for start in range(0, len(stream), chunk):
        decoded += parser.feed(stream[start:start + chunk])
    return decoded, parser


@pytest.fixture(scope='module')
def frame_check(tmp_path_factory) -> pathlib.Path:
    """Compile the host-side check with the machine's C compiler (strict C99)."""
    compiler = shutil.which('cc') or shutil.which('gcc')
    if compiler is None:
        pytest.skip('no C compiler (cc or gcc) on this machine for the host-side check')
    program = tmp_path_factory.mktemp('host_check') / 'minseg_frame_check'
    result = subprocess.run(
        [compiler, '-std=c99', '-pedantic', *STRICT_WARNINGS, '-O2', f'-I{SKETCH_DIR}',
         str(HOST_CHECK_SOURCE), '-o', str(program)],
        capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return program


def test_firmware_encoder_reproduces_the_protocol_test_vector(frame_check):
    assert _encode_counts(frame_check, [TEST_VECTOR_SAMPLE]) == [TEST_VECTOR]


def test_firmware_crc_gives_the_ccitt_false_check_value(frame_check):
    result = _run_check(frame_check, 'crc', b'123456789')
    assert result.returncode == 0, result.stderr.decode()
    assert result.stdout == b'0x29B1\n'


def test_firmware_crc_equals_the_python_crc(frame_check):
    rng = random.Random(6)
    for length in (0, 1, 2, 21, 255, 4096):
        data = bytes(rng.randrange(256) for _ in range(length))
        result = _run_check(frame_check, 'crc', data)
        assert result.returncode == 0, result.stderr.decode()
        assert int(result.stdout, 16) == crc16_ccitt_false(data), length


def test_python_parser_decodes_firmware_frames_exactly(frame_check):
    frames = _encode_counts(frame_check, SAMPLES)
    decoded, parser = _decode(frames)
    assert len(decoded) == len(SAMPLES)
    for got, sent in zip(decoded, SAMPLES):
        assert (got.accel, got.gyro, got.temp, got.seq, got.t_us) == (
            sent.accel, sent.gyro, sent.temp, sent.seq, sent.t_us)
        assert got.source == 'binary'
        assert got.saturated == any(g in (-32768, 32767) for g in sent.gyro)
    assert parser.counters.frames == len(SAMPLES)
    assert parser.counters.crc_failures == 0
    assert parser.counters.skipped_bytes == 0


def test_firmware_frames_equal_the_python_encoder(frame_check):
    assert _encode_counts(frame_check, SAMPLES) == [encode_frame(s) for s in SAMPLES]


def test_seq_and_t_us_wrap_around_reads_as_an_unbroken_stream(frame_check):
    frames = _encode_counts(frame_check, WRAP_SAMPLES)
    decoded, parser = _decode(frames)
    assert [s.seq for s in decoded] == [65534, 65535, 0, 1]
    assert [s.t_us for s in decoded] == [2**32 - 2, 2**32 - 1, 0, 1]
    assert parser.counters.seq_gaps == 0
    assert parser.counters.samples_lost == 0


def test_register_bytes_are_read_big_endian_like_the_mpu6050(frame_check):
    """The sketch encodes from the raw burst read: big-endian register pairs at 0x3B."""
    lines = ''.join(
        f'{s.seq} {s.t_us} ' + struct.pack('>7h', *_counts(s)).hex(' ') + '\n'
        for s in SAMPLES)
    result = _run_check(frame_check, 'registers', lines.encode('ascii'))
    assert result.returncode == 0, result.stderr.decode()
    assert _frames(result.stdout) == _encode_counts(frame_check, SAMPLES)


def test_host_check_rejects_counts_outside_int16(frame_check):
    result = _run_check(frame_check, 'counts', b'0 0 32768 0 0 0 0 0 0\n')
    assert result.returncode == 2
    assert b'out of int16 range' in result.stderr


def test_dlpf_is_the_widest_that_stays_below_nyquist(frame_check):
    result = _run_check(frame_check, 'rates', b'')
    assert result.returncode == 0, result.stderr.decode()
    rows = [tuple(int(v) for v in line.split()) for line in result.stdout.decode().splitlines()]
    assert [row[0] for row in rows] == list(range(25, 1001))
    # Register Map table 4.3, -3 dB bandwidths in Hz (accelerometer, gyro) of DLPF_CFG 1..5
    table = {1: (184, 188), 2: (94, 98), 3: (44, 42), 4: (21, 20), 5: (10, 10)}
    for rate, cfg, accel_bw, gyro_bw in rows:
        assert cfg in table, rate
        assert (accel_bw, gyro_bw) == table[cfg], rate
        assert 2 * max(table[cfg]) <= rate, rate
        if cfg > 1:
            assert 2 * max(table[cfg - 1]) > rate, rate
    chosen = {rate: cfg for rate, cfg, _, _ in rows}
    assert (chosen[25], chosen[100], chosen[1000]) == (5, 3, 1)


def test_firmware_headers_compile_as_strict_cpp(tmp_path):
    """The sketch compiles the headers as C++; hold them to the host's strictest warnings."""
    compiler = shutil.which('c++') or shutil.which('g++')
    if compiler is None:
        pytest.skip('no C++ compiler (c++ or g++) on this machine')
    result = subprocess.run(
        [compiler, '-x', 'c++', '-std=c++11', *STRICT_WARNINGS, '-fsyntax-only',
         f'-I{SKETCH_DIR}', str(HOST_CHECK_SOURCE)],
        capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 0, result.stderr


def _build(out: pathlib.Path, *args: str) -> subprocess.CompletedProcess:
    result = subprocess.run(
        ['bash', str(BUILD_SCRIPT), '--out', str(out), *args],
        capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
    if result.returncode == TOOLCHAIN_UNAVAILABLE:
        pytest.skip(f'Arduino AVR toolchain unavailable: {result.stderr.strip()}')
    return result


@pytest.fixture(scope='module')
def default_build(tmp_path_factory) -> tuple[subprocess.CompletedProcess, pathlib.Path]:
    """Build the sketch at its default settings for both boards."""
    out = tmp_path_factory.mktemp('avr_build')
    return _build(out), out


SIZE_LINE = re.compile(
    r'^(?P<board>mega|uno) \((?P<mcu>\w+)\): flash (?P<flash>\d+)/(?P<flash_max>\d+) bytes'
    r' \([\d.]+%\), RAM (?P<ram>\d+)/(?P<ram_max>\d+) bytes', re.MULTILINE)


def test_firmware_builds_for_mega_and_uno_and_reports_its_size(default_build):
    result, out = default_build
    assert result.returncode == 0, result.stderr
    sizes = {m['board']: m for m in SIZE_LINE.finditer(result.stdout)}
    assert sorted(sizes) == ['mega', 'uno'], result.stdout
    assert sizes['mega']['mcu'] == 'atmega2560'
    assert sizes['uno']['mcu'] == 'atmega328p'
    for board, size in sizes.items():
        assert 0 < int(size['flash']) <= int(size['flash_max']), board
        # leave at least half of the RAM to the stack (the Uno has 2 KiB)
        assert 0 < int(size['ram']) <= int(size['ram_max']) // 2, board
        hex_file = out / board / 'minseg_imu_stream.ino.hex'
        assert hex_file.read_text().startswith(':'), board


def test_sketch_and_headers_compile_without_warnings(default_build):
    result, out = default_build
    assert result.returncode == 0, result.stderr
    for board in ('mega', 'uno'):
        log = (out / f'{board}.log').read_text().splitlines()
        sketch_compiles = [line for line in log if 'minseg_imu_stream.ino.cpp.o' in line]
        assert sketch_compiles, board
        assert all('-Wall' in line and '-Wextra' in line for line in sketch_compiles), board
        ours = [line for line in log
                if 'warning:' in line and ('minseg_imu_stream' in line or '/sketch/' in line)]
        assert ours == [], board


def test_firmware_builds_at_1_khz_on_250000_baud(tmp_path):
    result = _build(tmp_path, '--rate', '1000', '--baud', '250000', 'uno')
    assert result.returncode == 0, result.stderr
    assert SIZE_LINE.search(result.stdout)


def test_firmware_refuses_a_rate_its_baud_cannot_carry(tmp_path):
    result = _build(tmp_path, '--rate', '1000', '--baud', '115200', 'uno')
    assert result.returncode == 1
    assert 'BAUD cannot carry RATE_HZ' in result.stderr
    assert not (tmp_path / 'uno' / 'minseg_imu_stream.ino.hex').exists()
