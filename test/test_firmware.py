"""
The MinSeg firmware: its frame encoder against the Python parser, its AVR build, its binary.

The host-side check (firmware/host_check/minseg_frame_check.c) compiles the very headers the
sketch includes with the machine's C compiler. The AVR build goes through firmware/build.sh,
which installs Debian's Arduino toolchain when it is missing; where that cannot be done the
build tests are skipped with the reason, never passed. The built binary then runs under
simavr with an emulated MPU-6050, first read straight from its pseudo-terminal, then by the
driver node.
"""

import dataclasses
import os
import pathlib
import random
import re
import select
import shutil
import struct
import subprocess
import termios
import time
import tty

from minseg_tilt.core.protocol import (
    crc16_ccitt_false, encode_frame, RawSample, StreamCounters, StreamParser)
from minseg_tilt.core.scaling import accel_counts_per_m_s2, gyro_counts_per_rad_s
from minseg_tilt.core.simulation import lab_session, simulate
from minseg_tilt.driver import DriverNode
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import wait_for
from sensor_msgs.msg import Imu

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


# The firmware binary itself under simavr (firmware/simavr/minseg_simavr.c): an emulated
# MPU-6050 on its I2C bus plays back the simulated MinSeg at 1 kHz, its UART0 goes to a
# pseudo-terminal. Slice of the lab session with the fast rotation, where the gyro saturates.
MOTION_START_S = 32.8
MOTION_DURATION_S = 2.5
SIMAVR_TIMEOUT_S = 120.0


@dataclasses.dataclass
class SimavrRun:
    """What came out of the pseudo-terminal, and the emulated sensor's final state."""

    samples: list[RawSample]
    messages: list[str]
    counters: StreamCounters | None
    sensor: dict[str, str]


@pytest.fixture(scope='module')
def emulator(tmp_path_factory) -> pathlib.Path:
    """Build minseg_simavr, installing libsimavr-dev when it is missing."""
    out = tmp_path_factory.mktemp('simavr')
    result = _build(out, 'simavr')
    assert result.returncode == 0, result.stderr
    return out / 'minseg_simavr'


@pytest.fixture(scope='module')
def motion(tmp_path_factory) -> tuple[pathlib.Path, np.ndarray]:
    """Write the simulated sensor output as int16 records "ax ay az temp gx gy gz" at 1 kHz."""
    recording = simulate(lab_session(), 1000.0)
    first = int(MOTION_START_S * 1000)
    counts = recording.counts[first:first + int(MOTION_DURATION_S * 1000)]
    temp = np.full((len(counts), 1), recording.model.temperature_raw)
    table = np.hstack((counts[:, :3], temp, counts[:, 3:])).astype('<i2')
    path = tmp_path_factory.mktemp('motion') / 'motion.i16'
    table.tofile(path)
    return path, table.astype(int)


def _run_simavr(emulator: pathlib.Path, elf: pathlib.Path, mcu: str, duration_s: float,
                *args: str, on_pty=None) -> SimavrRun:
    """Run the firmware for duration_s simulated seconds and decode what it sent."""
    process = subprocess.Popen(
        [str(emulator), '--elf', str(elf), '--mcu', mcu, '--duration', str(duration_s), *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        pty = next((line.split()[1] for line in process.stdout if line.startswith('pty ')), None)
        assert pty is not None, process.stderr.read()
        if on_pty is not None:
            on_pty(pty)
            process.wait(timeout=SIMAVR_TIMEOUT_S)
            return SimavrRun([], [], None, _sensor_state(process.stdout.read()))
        parser, samples = StreamParser('auto'), []
        fd = os.open(pty, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(fd, termios.TCSANOW)   # TCSAFLUSH would drop what is already queued
            deadline = time.monotonic() + SIMAVR_TIMEOUT_S
            while process.poll() is None and time.monotonic() < deadline:
                if select.select([fd], [], [], 0.05)[0]:
                    samples += parser.feed(_read_available(fd))
            samples += parser.feed(_read_available(fd))
        finally:
            os.close(fd)
        process.wait(timeout=10)
        return SimavrRun(samples, parser.pop_messages(), parser.counters,
                         _sensor_state(process.stdout.read()))
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def _read_available(fd: int) -> bytes:
    try:
        return os.read(fd, 1 << 16)
    except (BlockingIOError, OSError):
        return b''


def _sensor_state(output: str) -> dict[str, str]:
    line = next(line for line in output.splitlines() if line.startswith('mpu6050 '))
    return dict(field.split('=', 1) for field in line.split()[1:])


def _slot_spread_us(samples: list[RawSample], period_us: int) -> int:
    """Return how far the reads stray from their slots: t_us - seq * period, max - min."""
    offsets = [s.t_us - s.seq * period_us for s in samples]
    return max(offsets) - min(offsets)


def _matches_motion(sample: RawSample, table: np.ndarray) -> bool:
    """Check a frame holds the record of its read time (the read starts within 0.2 ms)."""
    row = [*sample.accel, sample.temp, *sample.gyro]
    return any(list(table[k]) == row for k in {sample.t_us // 1000, (sample.t_us + 200) // 1000})


def test_simavr_firmware_streams_the_emulated_motion_exactly(emulator, default_build, motion):
    _, out = default_build
    path, table = motion
    run = _run_simavr(emulator, out / 'mega' / 'minseg_imu_stream.ino.elf', 'atmega2560',
                      2.0, '--samples', str(path))
    assert run.sensor == {**run.sensor, 'PWR_MGMT_1': '0x01', 'SMPLRT_DIV': '0x00',
                          'CONFIG': '0x03', 'GYRO_CONFIG': '0x00', 'ACCEL_CONFIG': '0x08'}
    assert run.messages[0] == 'minseg_imu_stream: binary frame v1, 100 Hz, 250000 baud'
    assert run.messages[1].startswith('MPU-6050 ready: +-250 deg/s, +-4 g, DLPF_CFG 3 ')
    first_s = run.samples[0].t_us / 1e6
    assert abs(len(run.samples) - (2.0 - first_s) * 100) <= 2
    assert [s.seq for s in run.samples] == list(range(len(run.samples)))
    assert run.counters.crc_failures == 0 and run.counters.seq_gaps == 0
    assert _slot_spread_us(run.samples, 10_000) <= 20
    assert all(_matches_motion(s, table) for s in run.samples)
    assert any(s.saturated for s in run.samples)


def test_simavr_firmware_keeps_every_slot_at_1_khz(emulator, motion, tmp_path):
    # simavr's UART spends 11 bits per byte, so 1 kHz needs more than 250000 baud there
    result = _build(tmp_path, '--rate', '1000', '--baud', '500000', 'uno')
    assert result.returncode == 0, result.stderr
    path, table = motion
    run = _run_simavr(emulator, tmp_path / 'uno' / 'minseg_imu_stream.ino.elf', 'atmega328p',
                      1.0, '--samples', str(path))
    assert run.sensor['CONFIG'] == '0x01'
    assert run.messages[0] == 'minseg_imu_stream: binary frame v1, 1000 Hz, 500000 baud'
    assert abs(len(run.samples) - (1.0 - run.samples[0].t_us / 1e6) * 1000) <= 3
    assert run.counters.crc_failures == 0 and run.counters.seq_gaps == 0
    assert _slot_spread_us(run.samples, 1000) <= 100
    assert all(_matches_motion(s, table) for s in run.samples)


def test_simavr_refused_read_costs_its_slot_and_seq_shows_it(emulator, default_build, motion):
    _, out = default_build
    path, table = motion
    run = _run_simavr(emulator, out / 'mega' / 'minseg_imu_stream.ino.elf', 'atmega2560',
                      1.5, '--samples', str(path), '--fail-every', '7')
    failed = int(run.sensor['failed'])
    assert failed >= 15
    assert run.counters.seq_gaps == failed
    assert run.counters.samples_lost == failed
    steps = {b.seq - a.seq for a, b in zip(run.samples, run.samples[1:])}
    assert steps == {1, 2}
    assert _slot_spread_us(run.samples, 10_000) <= 20
    assert not any('stopped answering' in m for m in run.messages)
    assert all(_matches_motion(s, table) for s in run.samples)


def test_simavr_three_failed_reads_in_a_row_restart_the_sensor(emulator, default_build):
    _, out = default_build
    run = _run_simavr(emulator, out / 'mega' / 'minseg_imu_stream.ino.elf', 'atmega2560',
                      1.5, '--fail-every', '1')
    assert run.samples == []
    assert int(run.sensor['failed']) >= 3
    ready = [k for k, m in enumerate(run.messages) if m.startswith('MPU-6050 ready')]
    lost = [k for k, m in enumerate(run.messages)
            if m == 'MPU-6050 stopped answering; re-initialising']
    assert len(ready) >= 2 and lost and ready[0] < lost[0] < ready[1]


def test_simavr_missing_sensor_is_reported_and_nothing_is_streamed(emulator, default_build):
    _, out = default_build
    run = _run_simavr(emulator, out / 'uno' / 'minseg_imu_stream.ino.elf', 'atmega328p', 2.5,
                      '--no-sensor')
    assert run.samples == [] and run.counters.frames == 0
    missing = 'MPU-6050 not answering at I2C address 0x68; retrying in 1 s'
    assert run.messages.count(missing) >= 2


def test_simavr_wrong_who_am_i_is_reported_and_never_configured(emulator, default_build):
    _, out = default_build
    run = _run_simavr(emulator, out / 'uno' / 'minseg_imu_stream.ino.elf', 'atmega328p', 1.5,
                      '--who-am-i', '0x70')
    assert run.samples == [] and run.counters.frames == 0
    assert 'MPU-6050 WHO_AM_I is 0x70, expected 0x68 at I2C address 0x68; retrying in 1 s' \
        in run.messages
    assert run.sensor['PWR_MGMT_1'] == '0x40'  # still asleep: nothing was written


def test_driver_reads_the_real_firmware_under_simavr_end_to_end(ros, emulator, default_build,
                                                                motion):
    _, out = default_build
    path, table = motion
    received = ros.collect(Imu, 'imu/data_raw',
                           QoSProfile(depth=5000, reliability=ReliabilityPolicy.BEST_EFFORT))
    drivers = []

    def drive(pty: str) -> None:
        drivers.append(ros.start(DriverNode, parameter_overrides=[
            Parameter('port', value=pty), Parameter('baud', value=250000),
            Parameter('protocol', value='binary'), Parameter('reconnect_period', value=0.1)]))
        assert wait_for(lambda: len(received) >= 150, 30.0), f'{len(received)} messages'

    run = _run_simavr(emulator, out / 'mega' / 'minseg_imu_stream.ino.elf', 'atmega2560',
                      2.5, '--samples', str(path), '--realtime', on_pty=drive)
    assert run.sensor['CONFIG'] == '0x03'
    assert drivers[0].parser.counters.crc_failures == 0
    rad_s_per_count = 1.0 / gyro_counts_per_rad_s(250)
    m_s2_per_count = 1.0 / accel_counts_per_m_s2(4)
    rows: dict[tuple, list[int]] = {}
    for k, row in enumerate(table):
        rows.setdefault((*row[:3], *row[4:]), []).append(k)
    indices = []
    for msg in received[:150]:
        w, a = msg.angular_velocity, msg.linear_acceleration
        counts = [a.x / m_s2_per_count, a.y / m_s2_per_count, a.z / m_s2_per_count,
                  w.x / rad_s_per_count, w.y / rad_s_per_count, w.z / rad_s_per_count]
        np.testing.assert_allclose(counts, np.rint(counts), atol=1e-6)
        later = [k for k in rows.get(tuple(int(c) for c in np.rint(counts)), [])
                 if not indices or k > indices[-1]]
        assert later, 'a message holds no later record of the motion'
        indices.append(later[0])
    assert set(np.diff(indices)) <= {9, 10, 11}  # 100 Hz reads of the 1 kHz sensor
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
                       for m in received[:150]])
    assert np.median(np.abs(np.diff(stamps) - 0.010)) < 5e-4
