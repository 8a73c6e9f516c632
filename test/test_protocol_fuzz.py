"""
Property-based tests of the stream parser over all three formats (hypothesis).

The streams are built from pieces: valid frames and lines, comments, random bytes, text-like
noise, truncated frames and lines, frames with a flipped bit and bare sync bytes. What a
piece of noise can do to a valid frame or line is exactly what "touches" means below:

- a frame at offset p is lost only when a left-to-right scan decodes another valid frame (a
  sync, version 1 and a good CRC) at some q with p - 25 < q < p, i.e. noise that itself
  holds, or completes, a valid frame overlapping it. A truncated frame before it is harmless:
  its 25 bytes fail the CRC and the scan resumes at the byte after its sync.
- a line is lost only when it does not start a record (it does not follow a line end, the
  end of a decoded frame or the start of the stream) or when a decoded frame overlaps it.
"""

import dataclasses
import re
import struct

from hypothesis import given, HealthCheck, settings, strategies as st
from minseg_tilt.core.protocol import (crc16_ccitt_false, encode_frame, format_csv,
                                       format_i2cdevlib, FRAME_SIZE, MAX_LINE, RawSample,
                                       StreamParser)

SYNC = b'\xa5\x5a'
FRAME = struct.Struct('<2sBHI7hH')
PROTOCOLS = ('auto', 'binary', 'csv', 'i2cdevlib')
TEXT_SOURCES = {'auto': ('csv', 'i2cdevlib'), 'binary': (), 'csv': ('csv',),
                'i2cdevlib': ('i2cdevlib',)}
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

int16 = st.integers(-32768, 32767)
counts = st.tuples(int16, int16, int16)
uint32 = st.integers(0, 2**32 - 1)
frame_samples = st.builds(RawSample, accel=counts, gyro=counts, temp=int16,
                          seq=st.integers(0, 2**16 - 1), t_us=uint32)
csv_samples = st.builds(RawSample, accel=counts, gyro=counts,
                        t_us=st.one_of(st.none(), uint32), source=st.just('csv'))
i2cdevlib_samples = st.builds(RawSample, accel=counts, gyro=counts,
                              source=st.just('i2cdevlib'))
line_ends = st.sampled_from([b'\n', b'\r\n', b' \r\n'])
frames = frame_samples.map(encode_frame)
csv_lines = st.tuples(csv_samples, line_ends).map(lambda p: format_csv(p[0])[:-1] + p[1])
i2cdevlib_lines = i2cdevlib_samples.map(format_i2cdevlib)
comments = st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=30).map(
    lambda text: b'#' + text.encode() + b'\n')
text_noise = st.text(alphabet='0123456789,-+ \t\r\na/g:#x', max_size=40).map(str.encode)
valid_pieces = st.one_of(frames, csv_lines, i2cdevlib_lines)


def _truncated(encoded: bytes, cut: int) -> bytes:
    return encoded[:cut] if cut > 0 else encoded[cut:]


def _flipped(frame: bytes, bit: int) -> bytes:
    flipped = bytearray(frame)
    flipped[bit // 8] ^= 1 << bit % 8
    return bytes(flipped)


noise = st.one_of(
    st.binary(max_size=40),
    text_noise,
    st.tuples(valid_pieces, st.integers(-24, 24)).map(lambda p: _truncated(*p)),
    st.tuples(frames, st.integers(0, 8 * FRAME_SIZE - 1)).map(lambda p: _flipped(*p)),
    st.sampled_from([SYNC, SYNC + b'\x01', b'\xa5', b'\n', b'x' * (MAX_LINE + 5)]),
)
pieces = st.lists(st.one_of(valid_pieces, comments, noise), max_size=30)


def frame_at(stream: bytes, pos: int) -> RawSample | None:
    """Return the sample of a valid v1 frame at pos (independent of the parser), or None."""
    frame = stream[pos:pos + FRAME_SIZE]
    if len(frame) < FRAME_SIZE or frame[:2] != SYNC or frame[2] != 1:
        return None
    fields = FRAME.unpack(frame)
    if crc16_ccitt_false(frame[2:23]) != fields[11]:
        return None
    return RawSample(fields[4:7], fields[8:11], fields[7], fields[2], fields[3])


def scanned_frames(stream: bytes) -> list[tuple[int, RawSample]]:
    """Return (offset, sample) of the frames a left-to-right scan decodes: no overlaps."""
    decoded = []
    free = 0
    for pos in range(len(stream) - 1):
        if pos >= free:
            sample = frame_at(stream, pos)
            if sample is not None:
                decoded.append((pos, sample))
                free = pos + FRAME_SIZE
    return decoded


INT = re.compile(rb'[ \t]*([+-]?[0-9]+)[ \t]*')


def line_sample(line: bytes, sources) -> RawSample | None:
    """Return the sample of one line (without its LF) by the protocol doc, or None."""
    line = line.strip(b' \t\r')
    if 'i2cdevlib' in sources and line.startswith(b'a/g:'):
        fields, source = line[4:].split(), 'i2cdevlib'
        if len(fields) != 6 or not all(re.fullmatch(rb'[+-]?[0-9]+', f) for f in fields):
            return None
    elif 'csv' in sources and b',' in line:
        fields, source = line.split(b','), 'csv'
        if len(fields) not in (6, 7) or not all(INT.fullmatch(f) for f in fields):
            return None
    else:
        return None
    values = [int(f) for f in fields]
    t_us = values.pop(0) if len(values) == 7 else None
    if t_us is not None and not 0 <= t_us < 2**32:
        return None
    if not all(-32768 <= v <= 32767 for v in values):
        return None
    return RawSample(tuple(values[:3]), tuple(values[3:]), t_us=t_us, source=source)


def feed_in_chunks(parser: StreamParser, stream: bytes, cuts: list[int]) -> list[RawSample]:
    samples = []
    bounds = [0, *sorted(cuts), len(stream)]
    for start, stop in zip(bounds, bounds[1:]):
        samples += parser.feed(stream[start:stop])
    return samples


def record_starts(stream: bytes, decoded) -> set[int]:
    """Return where a text record can start: stream start, after LF, after a decoded frame."""
    starts = {0} | {i + 1 for i, byte in enumerate(stream) if byte == 0x0A}
    return starts | {pos + FRAME_SIZE for pos, _ in decoded}


def overlaps_a_frame(start: int, stop: int, decoded) -> bool:
    return any(pos < stop and start < pos + FRAME_SIZE for pos, _ in decoded)


@FUZZ
@given(st.binary(max_size=3000), st.sampled_from(PROTOCOLS),
       st.lists(st.integers(0, 3000), max_size=20))
def test_parser_never_raises_and_never_buffers_without_bound(stream, protocol, cuts):
    parser = StreamParser(protocol)
    bounds = [0, *sorted(c for c in cuts if c <= len(stream)), len(stream)]
    for start, stop in zip(bounds, bounds[1:]):
        parser.feed(stream[start:stop])
        assert parser.buffered <= MAX_LINE + 1
    assert all(value >= 0 for value in dataclasses.asdict(parser.counters).values())


@FUZZ
@given(pieces, st.sampled_from(PROTOCOLS), st.data())
def test_chunking_never_changes_samples_counters_or_messages(parts, protocol, data):
    stream = b''.join(parts)
    whole = StreamParser(protocol)
    expected = whole.feed(stream)
    cuts = data.draw(st.lists(st.integers(0, len(stream)), max_size=25))
    chunked = StreamParser(protocol)
    assert feed_in_chunks(chunked, stream, cuts) == expected
    assert chunked.counters == whole.counters
    assert chunked.pop_messages() == whole.pop_messages()
    assert chunked.buffered == whole.buffered


@FUZZ
@given(st.one_of(pieces.map(b''.join), st.binary(max_size=2000)), st.sampled_from(PROTOCOLS))
def test_every_sample_was_a_valid_frame_or_record_line_put_in(stream, protocol):
    samples = StreamParser(protocol).feed(stream)
    decoded = scanned_frames(stream) if protocol in ('auto', 'binary') else []
    binary = [s for s in samples if s.source == 'binary']
    assert binary == [sample for _, sample in decoded]
    sources = TEXT_SOURCES[protocol]
    records = []  # a record runs from its start to the first line end after it
    for start in record_starts(stream, decoded):
        end = stream.find(b'\n', start)
        if 0 <= end - start <= MAX_LINE:
            records.append(line_sample(stream[start:end], sources))
    for sample in samples:
        if sample.source != 'binary':
            assert sample.source in sources
            assert sample in records


@FUZZ
@given(st.lists(st.tuples(noise, frame_samples), max_size=15), noise,
       st.sampled_from(['auto', 'binary']), st.lists(st.integers(0, 2000), max_size=10))
def test_frames_in_noise_are_all_recovered_unless_noise_touches_them(parts, tail, protocol,
                                                                     cuts):
    stream = b''
    planted = []
    for garbage, sample in parts:
        stream += garbage
        planted.append((len(stream), sample))
        stream += encode_frame(sample)
    stream += tail
    samples = feed_in_chunks(StreamParser(protocol), stream,
                             [c for c in cuts if c <= len(stream)])
    binary = [s for s in samples if s.source == 'binary']
    valid = {q for q in range(len(stream)) if frame_at(stream, q) is not None}
    untouched = [sample for pos, sample in planted
                 if not any(q in valid for q in range(pos - FRAME_SIZE + 1, pos))]
    assert is_subsequence(untouched, binary)


@FUZZ
@given(st.sampled_from(PROTOCOLS[0:1] + PROTOCOLS[2:]), st.data())
def test_lines_in_noise_are_all_recovered_unless_noise_touches_them(protocol, data):
    line_kinds = {'csv': csv_lines, 'i2cdevlib': i2cdevlib_lines}
    lines = st.one_of(*(line_kinds[s] for s in TEXT_SOURCES[protocol]))
    parts = data.draw(st.lists(st.tuples(noise, lines), max_size=15))
    stream = b''
    planted = []
    for garbage, line in parts:
        stream += garbage
        planted.append((len(stream), line))
        stream += line
    stream += b'\n' * FRAME_SIZE  # completes any frame the noise began at the end
    cuts = data.draw(st.lists(st.integers(0, len(stream)), max_size=10))
    samples = feed_in_chunks(StreamParser(protocol), stream, cuts)
    decoded = scanned_frames(stream) if protocol == 'auto' else []
    starts = record_starts(stream, decoded)
    untouched = [line_sample(line[:-1], TEXT_SOURCES[protocol]) for pos, line in planted
                 if pos in starts and not overlaps_a_frame(pos, pos + len(line), decoded)]
    assert is_subsequence(untouched, [s for s in samples if s.source != 'binary'])


@FUZZ
@given(pieces, st.sampled_from(['csv', 'i2cdevlib']),
       st.lists(st.integers(0, 3000), max_size=10))
def test_text_protocols_decode_exactly_the_valid_lines_between_line_ends(
        parts, protocol, cuts):
    stream = b''.join(parts)
    parser = StreamParser(protocol)
    samples = feed_in_chunks(parser, stream, [c for c in cuts if c <= len(stream)])
    lines = stream.split(b'\n')[:-1]
    kept = [line for line in lines if len(line) <= MAX_LINE]
    expected = [line_sample(line, (protocol,)) for line in kept]
    messages = [line.strip(b' \t\r')[1:].strip().decode('utf-8', 'replace') for line in kept
                if line.strip(b' \t\r').startswith(b'#')]
    assert samples == [s for s in expected if s is not None]
    assert parser.pop_messages() == messages
    assert parser.counters.skipped_lines == len(lines) - len(samples) - len(messages)


def is_subsequence(needles: list, haystack: list) -> bool:
    """Return True when needles appear in haystack in order (not necessarily adjacent)."""
    remaining = iter(haystack)
    return all(any(item == needle for item in remaining) for needle in needles)
