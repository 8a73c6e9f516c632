"""
The MinSeg's serial stream: binary v1 frames, CSV lines and i2cdevlib lines.

Wire formats as in serial-protocol.md. ``StreamParser`` decodes any of them incrementally:
bytes may be split anywhere across ``feed()`` calls, garbage is skipped by scanning for the
sync bytes or the next line end, and every byte or line that does not become a sample is
counted in ``StreamCounters``. Raw counts stay raw: scaling to SI is the driver's job.
"""

import binascii
from collections import deque
from dataclasses import dataclass
import re
import struct

from minseg_tilt.core.scaling import INT16_MAX, INT16_MIN

PROTOCOLS = ('auto', 'binary', 'csv', 'i2cdevlib')
SYNC = b'\xa5\x5a'
VERSION = 1
FRAME_SIZE = 25
MAX_LINE = 256  # bytes before the line end; a longer line is discarded, never buffered
MAX_MESSAGES = 100  # firmware messages kept until pop_messages()
SEQ_MODULUS = 1 << 16
T_US_MODULUS = 1 << 32

_FRAME = struct.Struct('<2sBHI7hH')  # sync, version, seq, t_us, ax ay az temp gx gy gz, crc
_CRC_START = 2
_CRC_END = FRAME_SIZE - 2
_SYNC_FIRST = SYNC[0]
_VERSION_BYTE = 2
SATURATION_COUNTS = (INT16_MIN, INT16_MAX)  # a gyro count at either end is off scale
_TEXT_INT = re.compile(rb'[ \t]*[+-]?[0-9]+[ \t]*')
_I2CDEVLIB_PREFIX = b'a/g:'


@dataclass(frozen=True, slots=True)
class RawSample:
    """One MPU-6050 reading in raw counts, register order, sensor frame."""

    accel: tuple[int, int, int]
    gyro: tuple[int, int, int]
    temp: int | None = None
    seq: int | None = None
    t_us: int | None = None
    source: str = 'binary'

    @property
    def saturated(self) -> bool:
        """Return True when a gyro axis sits at -32768 or +32767 (the rate is off scale)."""
        gx, gy, gz = self.gyro
        return gx in SATURATION_COUNTS or gy in SATURATION_COUNTS or gz in SATURATION_COUNTS


@dataclass(slots=True)
class StreamCounters:
    """
    What a StreamParser has seen since it was made (reset() keeps them).

    ``frames`` counts decoded samples of every format (binary frames and text lines).
    ``skipped_bytes`` counts bytes of runs that end at a sync without a line end, and the
    first byte of each frame dropped for its CRC or version (the scan resumes after it).
    ``skipped_lines`` counts newline-terminated lines that are not samples or comments,
    overlong ones included. ``samples_lost`` is the number of missing sequence numbers.
    """

    frames: int = 0
    crc_failures: int = 0
    bad_version: int = 0
    skipped_bytes: int = 0
    skipped_lines: int = 0
    seq_gaps: int = 0
    samples_lost: int = 0
    saturated: int = 0


def crc16_ccitt_false(data: bytes) -> int:
    """Return the CRC-16/CCITT-FALSE of data (poly 0x1021, init 0xFFFF, no reflection)."""
    return binascii.crc_hqx(data, 0xFFFF)


def _check_int16(values) -> None:
    for value in values:
        if not INT16_MIN <= value <= INT16_MAX:
            raise ValueError(f'raw count {value} is outside int16')


def encode_frame(sample: RawSample) -> bytes:
    """
    Return the 25-byte binary v1 frame of sample (seq mod 2**16, t_us mod 2**32).

    A missing temp is sent as 0; seq and t_us are required.
    """
    if sample.seq is None or sample.t_us is None:
        raise ValueError('a binary frame needs seq and t_us')
    temp = 0 if sample.temp is None else sample.temp
    _check_int16((*sample.accel, temp, *sample.gyro))
    body = _FRAME.pack(SYNC, VERSION, sample.seq % SEQ_MODULUS, sample.t_us % T_US_MODULUS,
                       *sample.accel, temp, *sample.gyro, 0)
    crc = crc16_ccitt_false(body[_CRC_START:_CRC_END])
    return body[:_CRC_END] + crc.to_bytes(2, 'little')


def format_csv(sample: RawSample) -> bytes:
    """Return the CSV line of sample: t_us (mod 2**32) first when set, then ax..gz."""
    _check_int16((*sample.accel, *sample.gyro))
    fields = (*sample.accel, *sample.gyro)
    if sample.t_us is not None:
        fields = (sample.t_us % T_US_MODULUS, *fields)
    return ','.join(str(v) for v in fields).encode('ascii') + b'\n'


def format_i2cdevlib(sample: RawSample) -> bytes:
    """Return the line the i2cdevlib MPU6050_raw example prints for sample."""
    _check_int16((*sample.accel, *sample.gyro))
    return ('a/g:\t' + '\t'.join(str(v) for v in (*sample.accel, *sample.gyro))
            + '\r\n').encode('ascii')


def _text_ints(fields: list[bytes]) -> list[int] | None:
    for field in fields:
        if _TEXT_INT.fullmatch(field) is None:
            return None
    return [int(field) for field in fields]


def parse_csv_line(line: bytes) -> RawSample | None:
    """Return the sample of one CSV line (no line end), or None when it is not one."""
    fields = line.split(b',')
    if len(fields) not in (6, 7):
        return None
    values = _text_ints(fields)
    if values is None:
        return None
    t_us = values.pop(0) if len(values) == 7 else None
    if t_us is not None and not 0 <= t_us < T_US_MODULUS:
        return None
    for value in values:
        if not INT16_MIN <= value <= INT16_MAX:
            return None
    return RawSample(tuple(values[:3]), tuple(values[3:]), t_us=t_us, source='csv')


def parse_i2cdevlib_line(line: bytes) -> RawSample | None:
    """Return the sample of one ``a/g:`` line (no line end), or None when it is not one."""
    if not line.startswith(_I2CDEVLIB_PREFIX):
        return None
    fields = line[len(_I2CDEVLIB_PREFIX):].split()
    if len(fields) != 6:
        return None
    values = _text_ints(fields)
    if values is None:
        return None
    for value in values:
        if not INT16_MIN <= value <= INT16_MAX:
            return None
    return RawSample(tuple(values[:3]), tuple(values[3:]), source='i2cdevlib')


class StreamParser:
    """
    Decode the MinSeg's byte stream into RawSamples, incrementally.

    protocol is 'binary', 'csv', 'i2cdevlib' or 'auto'. In 'auto' the decision is made per
    frame or line: a sync pair starts a binary frame, anything else is text up to the line
    end (or up to the next sync, which a text line can never contain). So a banner before
    binary frames, or firmware messages between them, are fine.

    A binary frame whose version is not 1 or whose CRC fails is dropped and counted, and the
    scan resumes at the byte after its sync. Text lines end at LF (CR before it is ignored);
    spaces around fields are allowed; lines starting with '#' are firmware messages, kept for
    pop_messages(). A line longer than MAX_LINE bytes is discarded as it comes and counted
    once. The stream is taken to start at a record boundary: a line cut so that it still
    reads as six or seven integers cannot be told from a whole one.
    """

    def __init__(self, protocol: str = 'auto') -> None:
        if protocol not in PROTOCOLS:
            raise ValueError(f'protocol must be one of {PROTOCOLS}, got {protocol!r}')
        self.protocol = protocol
        self.counters = StreamCounters()
        self.detected: str | None = None
        self._binary = protocol in ('auto', 'binary')
        self._text = protocol != 'binary'
        self._buf = bytearray()
        self._messages: deque[str] = deque(maxlen=MAX_MESSAGES)
        self._discarding = False  # inside an overlong text run
        self._discarded = 0  # bytes of that run dropped so far
        self._last_seq: int | None = None

    @property
    def buffered(self) -> int:
        """Return how many bytes wait for the rest of their frame or line."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget buffered bytes and the sequence (as after reopening the port); keep counters."""
        self._buf.clear()
        self._discarding = False
        self._discarded = 0
        self._last_seq = None

    def pop_messages(self) -> list[str]:
        """Return the '#' comment lines seen since the last call, without the '#'."""
        messages = list(self._messages)
        self._messages.clear()
        return messages

    def feed(self, data: bytes) -> list[RawSample]:
        """Consume data (any chunk of the stream) and return the samples it completes."""
        buf = self._buf
        buf += data
        samples: list[RawSample] = []
        end = len(buf)
        pos = 0
        counters = self.counters
        binary = self._binary
        while pos < end:
            if binary and buf[pos] == _SYNC_FIRST and buf.startswith(SYNC, pos):
                if self._discarding:
                    self._end_run_at_sync(0)
                if end - pos <= _VERSION_BYTE:
                    break
                if buf[pos + _VERSION_BYTE] != VERSION:
                    counters.bad_version += 1
                    counters.skipped_bytes += 1
                    pos += 1
                    continue
                if end - pos < FRAME_SIZE:
                    break
                fields = _FRAME.unpack_from(buf, pos)
                if binascii.crc_hqx(buf[pos + _CRC_START:pos + _CRC_END], 0xFFFF) != fields[11]:
                    counters.crc_failures += 1
                    counters.skipped_bytes += 1
                    pos += 1
                    continue
                sample = RawSample(fields[4:7], fields[8:11], fields[7], fields[2], fields[3])
                self._count_sequence(fields[2])
                samples.append(sample)
                pos += FRAME_SIZE
            elif self._text:
                pos, wait = self._text_run(buf, pos, end, samples)
                if wait:
                    break
            else:
                pos = self._skip_to_sync(buf, pos, end)
                if pos < end and not buf.startswith(SYNC, pos):
                    break
        del buf[:pos]
        if samples:
            counters.frames += len(samples)
            last = samples[-1]
            self.detected = last.source
            counters.saturated += sum(1 for s in samples if s.saturated)
        return samples

    def _count_sequence(self, seq: int) -> None:
        last = self._last_seq
        self._last_seq = seq
        if last is None:
            return
        step = (seq - last) % SEQ_MODULUS
        if step == 1:
            return
        self.counters.seq_gaps += 1
        if step < SEQ_MODULUS // 2 and step != 0:
            self.counters.samples_lost += step - 1

    def _skip_to_sync(self, buf: bytearray, pos: int, end: int) -> int:
        """Count the bytes up to the next sync as skipped; return where scanning goes on."""
        sync = buf.find(SYNC, pos)
        if sync < 0:
            sync = end - 1 if buf[end - 1] == _SYNC_FIRST else end
        self.counters.skipped_bytes += sync - pos
        return sync

    def _text_run(self, buf: bytearray, pos: int, end: int,
                  samples: list) -> tuple[int, bool]:
        """Handle the text run at pos; return the next position and whether to wait for more."""
        limit = min(end, pos + MAX_LINE + 1)
        newline = buf.find(b'\n', pos, limit)
        sync = -1
        if self._binary:
            sync = buf.find(SYNC, pos, newline if newline >= 0 else min(end, limit + 1))
        if sync >= 0:
            self._end_run_at_sync(sync - pos)
            return sync, False
        if newline >= 0:
            if self._discarding:
                self.counters.skipped_lines += 1
                self._discarding = False
                self._discarded = 0
            else:
                self._line(bytes(buf[pos:newline]), samples)
            return newline + 1, False
        stop = limit
        if stop == end and self._binary and buf[end - 1] == _SYNC_FIRST:
            stop -= 1  # may be the first half of a sync
        if self._discarding or stop - pos > MAX_LINE:
            self._discarding = True
            self._discarded += stop - pos
            return stop, limit == end
        return pos, True

    def _end_run_at_sync(self, length: int) -> None:
        """Count a text run that a sync ends, length bytes after any already discarded."""
        self.counters.skipped_bytes += self._discarded + length
        self._discarding = False
        self._discarded = 0

    def _line(self, line: bytes, samples: list) -> None:
        line = line.strip(b' \t\r')
        if line.startswith(b'#'):
            self._messages.append(line[1:].strip().decode('utf-8', 'replace'))
            return
        sample = None
        if self.protocol != 'i2cdevlib' and b',' in line:
            sample = parse_csv_line(line)
        elif self.protocol != 'csv':
            sample = parse_i2cdevlib_line(line)
        if sample is None:
            self.counters.skipped_lines += 1
        else:
            samples.append(sample)
