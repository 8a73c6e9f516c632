"""The serial stream parser and encoders against serial-protocol.md, case by case."""

import dataclasses

from minseg_tilt.core.protocol import (crc16_ccitt_false, encode_frame, format_csv,
                                       format_i2cdevlib, FRAME_SIZE, MAX_LINE, RawSample,
                                       StreamParser)
import pytest

# serial-protocol.md, section 1: seq 42, t_us 1 000 000, lying flat, gyro bias 70 counts.
TEST_VECTOR = bytes.fromhex(
    'a5 5a 01 2a 00 40 42 0f 00 00 00 00 00 00 20 c0 f9 46 00 00 00 00 00 1b 76')
TEST_VECTOR_SAMPLE = RawSample(
    accel=(0, 0, 8192), gyro=(70, 0, 0), temp=-1600, seq=42, t_us=1_000_000)


def frame_sample(seq: int, t_us: int | None = None, gyro=(70, -3, 2)) -> RawSample:
    """Return a binary-frame sample numbered seq, 1 ms apart by default."""
    return RawSample(accel=(seq % 97, -seq % 89, 8192), gyro=gyro, temp=-1600, seq=seq,
                     t_us=seq * 1000 if t_us is None else t_us)


def text_sample(source: str, i: int = 0, t_us: int | None = None) -> RawSample:
    """Return what a text line carries: counts, t_us for 7-field CSV, no temp or seq."""
    return RawSample(accel=(i, -2 * i, 8190 + i), gyro=(70 + i, -i, 3), t_us=t_us,
                     source=source)


def frames(*seqs: int) -> bytes:
    return b''.join(encode_frame(frame_sample(s)) for s in seqs)


def decode(stream: bytes, protocol: str = 'auto', chunk: int | None = None):
    """Feed stream in pieces of chunk bytes (all at once by default); return samples, parser."""
    parser = StreamParser(protocol)
    chunk = chunk or max(1, len(stream))
    samples = []
    for start in range(0, len(stream), chunk):
        samples += parser.feed(stream[start:start + chunk])
    return samples, parser


def counters(parser: StreamParser, **nonzero: int) -> dict:
    """Return the parser's counters as a dict, to compare with the expected nonzero ones."""
    expected = dict.fromkeys(dataclasses.asdict(parser.counters), 0)
    expected.update(nonzero)
    return expected


def test_crc_gives_the_ccitt_false_check_value():
    assert crc16_ccitt_false(b'123456789') == 0x29B1
    assert crc16_ccitt_false(b'') == 0xFFFF


@pytest.mark.parametrize('protocol', ['auto', 'binary'])
def test_test_vector_decodes_to_exactly_its_values(protocol):
    samples, parser = decode(TEST_VECTOR, protocol)
    assert samples == [TEST_VECTOR_SAMPLE]
    assert samples[0].source == 'binary'
    assert parser.detected == 'binary'
    assert dataclasses.asdict(parser.counters) == counters(parser, frames=1)


def test_encoding_the_test_vector_values_reproduces_its_bytes():
    assert encode_frame(TEST_VECTOR_SAMPLE) == TEST_VECTOR


def test_encoder_takes_seq_and_t_us_modulo_their_width():
    wide = dataclasses.replace(TEST_VECTOR_SAMPLE, seq=42 + 3 * 2**16, t_us=1_000_000 + 2**32)
    assert encode_frame(wide) == TEST_VECTOR


@pytest.mark.parametrize('sample, message', [
    (dataclasses.replace(TEST_VECTOR_SAMPLE, seq=None), 'seq'),
    (dataclasses.replace(TEST_VECTOR_SAMPLE, t_us=None), 't_us'),
    (dataclasses.replace(TEST_VECTOR_SAMPLE, accel=(0, 0, 32768)), 'int16'),
    (dataclasses.replace(TEST_VECTOR_SAMPLE, temp=-32769), 'int16'),
])
def test_encoder_refuses_what_a_frame_cannot_hold(sample, message):
    with pytest.raises(ValueError, match=message):
        encode_frame(sample)


@pytest.mark.parametrize('sample, line', [
    (text_sample('csv', 1), b'1,-2,8191,71,-1,3\n'),
    (text_sample('csv', 1, t_us=2**32 - 1), b'4294967295,1,-2,8191,71,-1,3\n'),
    (text_sample('i2cdevlib', 1), b'a/g:\t1\t-2\t8191\t71\t-1\t3\r\n'),
])
def test_text_formatters_write_the_documented_lines(sample, line):
    formatter = format_i2cdevlib if sample.source == 'i2cdevlib' else format_csv
    assert formatter(sample) == line


ROUND_TRIPS = [
    # (encoded bytes, protocols that accept them, the sample they carry)
    (encode_frame(frame_sample(7)), ('auto', 'binary'), frame_sample(7)),
    (format_csv(text_sample('csv', 5)), ('auto', 'csv'), text_sample('csv', 5)),
    (format_csv(text_sample('csv', 5, t_us=123456)), ('auto', 'csv'),
     text_sample('csv', 5, t_us=123456)),
    (format_i2cdevlib(text_sample('i2cdevlib', 5)), ('auto', 'i2cdevlib'),
     text_sample('i2cdevlib', 5)),
]


@pytest.mark.parametrize('encoded, protocols, sample', ROUND_TRIPS)
@pytest.mark.parametrize('protocol', ['auto', 'binary', 'csv', 'i2cdevlib'])
def test_each_format_decodes_only_where_its_protocol_accepts_it(encoded, protocols, sample,
                                                                protocol):
    samples, parser = decode(encoded * 3 + b'\n', protocol)
    if protocol in protocols:
        assert samples == [sample] * 3
        assert parser.detected == sample.source
    else:
        assert samples == []
        assert parser.detected is None
        c = parser.counters
        assert c.skipped_bytes + c.skipped_lines + c.crc_failures > 0


@pytest.mark.parametrize('encoded, protocols, sample', ROUND_TRIPS)
def test_every_split_point_of_a_frame_or_line_gives_the_same_sample(encoded, protocols,
                                                                    sample):
    for split in range(1, len(encoded)):
        parser = StreamParser(protocols[1])
        assert parser.feed(encoded[:split]) == []
        assert parser.feed(encoded[split:]) == [sample], split
    byte_by_byte, _ = decode(encoded, protocols[0], chunk=1)
    assert byte_by_byte == [sample]


MIXED_STREAM = (b'MinSeg IMU stream\r\n# firmware 1.0\n' + frames(1, 2)
                + format_csv(text_sample('csv', 3)) + b'\xa5\x5a\x01junk' + frames(3)
                + format_i2cdevlib(text_sample('i2cdevlib', 4)) + b'x' * 300 + b'\n' + frames(4)
                + b'y' * 300 + frames(5))


def test_every_split_point_of_a_mixed_stream_gives_the_same_result():
    whole, reference = decode(MIXED_STREAM)
    assert [s.source for s in whole] == ['binary', 'binary', 'csv', 'binary', 'i2cdevlib',
                                         'binary', 'binary']
    for split in range(1, len(MIXED_STREAM)):
        parser = StreamParser()
        samples = parser.feed(MIXED_STREAM[:split]) + parser.feed(MIXED_STREAM[split:])
        assert samples == whole, split
        assert parser.counters == reference.counters, split
        assert parser.pop_messages() == ['firmware 1.0']


@pytest.mark.parametrize('protocol', ['auto', 'binary'])
def test_garbage_before_and_between_frames_is_skipped_and_counted(protocol):
    garbage = [b'\x00\xff\x13\x37', b'\xa5', b'\x5a\x5a\xa5\xa5\x00', b'\xa5\x5a\x01\x00\x00']
    stream = (garbage[0] + frames(1) + garbage[1] + frames(2) + garbage[2] + frames(3)
              + garbage[3] + frames(4))
    samples, parser = decode(stream, protocol, chunk=5)
    assert samples == [frame_sample(s) for s in (1, 2, 3, 4)]
    # the last garbage starts like a frame: its CRC fails and the scan goes on after its sync
    assert dataclasses.asdict(parser.counters) == counters(
        parser, frames=4, skipped_bytes=sum(len(g) for g in garbage), crc_failures=1)


@pytest.mark.parametrize('byte', range(FRAME_SIZE))
def test_a_corrupted_frame_is_dropped_and_its_neighbours_recovered(byte):
    stream = bytearray(frames(10, 11, 12))
    for bit in range(8):
        corrupted = bytearray(stream)
        corrupted[FRAME_SIZE + byte] ^= 1 << bit
        samples, parser = decode(bytes(corrupted), 'auto', chunk=7)
        assert samples == [frame_sample(10), frame_sample(12)], (byte, bit)
        c = parser.counters
        assert (c.seq_gaps, c.samples_lost) == (1, 1)
        if byte >= 3:
            assert (c.crc_failures, c.bad_version) == (1, 0)
        elif byte == 2:
            assert (c.crc_failures, c.bad_version) == (0, 1)
        else:
            assert (c.crc_failures, c.bad_version) == (0, 0)  # no sync: plain garbage


def test_a_frame_of_another_version_is_counted_and_skipped():
    other = bytearray(encode_frame(frame_sample(2)))
    other[2] = 2
    other[23:25] = crc16_ccitt_false(bytes(other[2:23])).to_bytes(2, 'little')
    samples, parser = decode(frames(1) + bytes(other) + frames(3), 'binary')
    assert samples == [frame_sample(1), frame_sample(3)]
    assert dataclasses.asdict(parser.counters) == counters(
        parser, frames=2, bad_version=1, skipped_bytes=FRAME_SIZE, seq_gaps=1, samples_lost=1)


@pytest.mark.parametrize('seqs, gaps, lost', [
    ((500,), 0, 0),  # the first frame is never a gap
    ((1, 2, 3, 4), 0, 0),
    ((1, 2, 5, 6), 1, 2),
    ((1, 3, 5, 9), 3, 5),
    ((65534, 65535, 0, 1), 0, 0),  # wrap-around
    ((65535, 2), 1, 2),  # a gap across the wrap
    ((100, 101, 0, 1), 1, 0),  # backwards: the board restarted its count, loss unknown
    ((7, 7), 1, 0),  # a repeated number
])
def test_sequence_gaps_count_the_missing_numbers(seqs, gaps, lost):
    _, parser = decode(frames(*seqs), 'binary')
    assert (parser.counters.seq_gaps, parser.counters.samples_lost) == (gaps, lost)


def test_reset_drops_the_partial_frame_and_the_sequence_but_keeps_counters():
    parser = StreamParser('binary')
    assert parser.feed(frames(10) + frames(11)[:12]) == [frame_sample(10)]
    assert parser.buffered == 12
    parser.reset()
    assert parser.buffered == 0
    assert parser.feed(frames(500)) == [frame_sample(500)]
    assert dataclasses.asdict(parser.counters) == counters(parser, frames=2)


def test_saturated_gyro_samples_are_marked_and_counted():
    gyros = [(32767, 0, 0), (0, -32768, 0), (0, 0, 32766), (-32767, 5, 5)]
    stream = b''.join(encode_frame(frame_sample(i, gyro=g)) for i, g in enumerate(gyros))
    stream += format_csv(RawSample((0, 0, 0), (0, 0, -32768), source='csv'))
    samples, parser = decode(stream)
    assert [s.saturated for s in samples] == [True, True, False, False, True]
    assert parser.counters.saturated == 3


@pytest.mark.parametrize('line, sample', [
    (b'1,2,3,4,5,6\n', RawSample((1, 2, 3), (4, 5, 6), source='csv')),
    (b' 1 , -2,3 ,+4,\t5, 6 \r\n', RawSample((1, -2, 3), (4, 5, 6), source='csv')),
    (b'0,-32768,32767,0,0,0\n', RawSample((0, -32768, 32767), (0, 0, 0), source='csv')),
    (b'4294967295,1,2,3,4,5,6\n', RawSample((1, 2, 3), (4, 5, 6), t_us=2**32 - 1,
                                            source='csv')),
    (b'0,1,2,3,4,5,6\r\n', RawSample((1, 2, 3), (4, 5, 6), t_us=0, source='csv')),
    (b'a/g:\t1\t2\t3\t4\t5\t6\r\n', RawSample((1, 2, 3), (4, 5, 6), source='i2cdevlib')),
    (b'a/g: -1  -2 -3\t-4 -5 -6\n',
     RawSample((-1, -2, -3), (-4, -5, -6), source='i2cdevlib')),
])
def test_text_lines_in_their_accepted_spellings(line, sample):
    assert decode(line)[0] == [sample]


@pytest.mark.parametrize('line', [
    b'32768,0,0,0,0,0\n',  # outside int16: rejected, never clipped
    b'0,0,0,0,0,-32769\n',
    b'4294967296,0,0,0,0,0,0\n',  # t_us outside uint32
    b'-1,0,0,0,0,0,0\n',
    b'a/g:\t0\t0\t40000\t0\t0\t0\r\n',
    b'1,2,3,4,5\n',  # five fields
    b'1,2,3,4,5,6,7,8\n',  # eight
    b'1,2,3,4,5,x\n',
    b'1,2,3,4,5,6.0\n',
    b'1,2,3,4,5,1_0\n',
    b'1,2,3,4,,6\n',
    b'1,2,3 4,5,6,7\n',
    b'a/g:\t1\t2\t3\t4\t5\r\n',
    b'g/a:\t1\t2\t3\t4\t5\t6\r\n',
    b'\n',
    b'Hello MinSeg\r\n',
])
def test_lines_that_are_not_samples_are_skipped_and_counted(line):
    samples, parser = decode(line + format_csv(text_sample('csv')))
    assert samples == [text_sample('csv')]
    assert dataclasses.asdict(parser.counters) == counters(parser, frames=1, skipped_lines=1)


@pytest.mark.parametrize('protocol', ['csv', 'i2cdevlib', 'auto'])
def test_comment_lines_are_firmware_messages_not_skipped_lines(protocol):
    _, parser = decode(b'# calibrating gyro\r\n#ready\n', protocol)
    assert parser.pop_messages() == ['calibrating gyro', 'ready']
    assert parser.pop_messages() == []
    assert dataclasses.asdict(parser.counters) == counters(parser)


@pytest.mark.parametrize('banner', [b'MinSeg IMU v1\r\n', b'\x00\xfe\r\nMinSeg\n'])
def test_a_banner_before_binary_frames_is_skipped_in_auto(banner):
    samples, parser = decode(banner + frames(1, 2, 3), 'auto', chunk=4)
    assert samples == [frame_sample(s) for s in (1, 2, 3)]
    assert parser.counters.skipped_lines == banner.count(b'\n')
    assert parser.counters.skipped_bytes == 0


def test_text_and_binary_interleave_in_auto():
    csv = text_sample('csv', 9, t_us=9000)
    stream = (frames(1) + b'# message\n' + frames(2) + format_csv(csv) + frames(3))
    samples, parser = decode(stream, 'auto', chunk=3)
    assert samples == [frame_sample(1), frame_sample(2), csv, frame_sample(3)]
    assert parser.pop_messages() == ['message']
    assert parser.counters.seq_gaps == 0


@pytest.mark.parametrize('chunk', [1, 7, 4096])
@pytest.mark.parametrize('protocol', ['csv', 'auto'])
def test_an_overlong_line_is_discarded_as_it_comes_and_counted_once(chunk, protocol):
    line = format_csv(text_sample('csv'))
    parser = StreamParser(protocol)
    samples = parser.feed(line)
    overlong = b'1,' * 50_000 + b'\n'
    most = 0
    for start in range(0, len(overlong), chunk):
        samples += parser.feed(overlong[start:start + chunk])
        most = max(most, parser.buffered)
    samples += parser.feed(line)
    assert samples == [text_sample('csv')] * 2
    assert most <= MAX_LINE + 1
    assert dataclasses.asdict(parser.counters) == counters(parser, frames=2, skipped_lines=1)


@pytest.mark.parametrize('length, skipped', [(MAX_LINE, 0), (MAX_LINE + 1, 1)])
def test_the_longest_line_kept_is_max_line_bytes(length, skipped):
    line = b'1,2,3,4,5,6'.ljust(length - 1) + b'\r\n'
    assert len(line) == length + 1
    samples, parser = decode(line)
    assert len(samples) == 1 - skipped
    assert parser.counters.skipped_lines == skipped


def test_a_run_without_line_end_before_a_frame_is_skipped_bytes_in_auto():
    samples, parser = decode(b'x' * 1000 + frames(1), 'auto', chunk=10)
    assert samples == [frame_sample(1)]
    assert dataclasses.asdict(parser.counters) == counters(parser, frames=1,
                                                           skipped_bytes=1000)


@pytest.mark.parametrize('formatter, source', [(format_csv, 'csv'),
                                               (format_i2cdevlib, 'i2cdevlib')])
def test_crlf_and_lf_line_ends_mix_freely(formatter, source):
    lines = [formatter(text_sample(source, i)).rstrip(b'\r\n') for i in range(6)]
    ends = [b'\r\n', b'\n', b'\n', b'\r\n', b'\n\r', b'\n']
    stream = b''.join(line + end for line, end in zip(lines, ends))
    samples, parser = decode(stream, 'auto', chunk=5)
    assert samples == [text_sample(source, i) for i in range(6)]
    assert parser.counters.skipped_lines == 0


@pytest.mark.parametrize('stream, source', [
    (b',8192,70,0,0\r\n' + format_csv(text_sample('csv', 1)), 'csv'),
    (b'0\t8192\t70\t0\t0\r\n' + format_i2cdevlib(text_sample('i2cdevlib', 1)), 'i2cdevlib'),
])
@pytest.mark.parametrize('protocol', ['auto', 'text'])
def test_a_stream_that_starts_mid_line_skips_the_half_line(stream, source, protocol):
    samples, parser = decode(stream, source if protocol == 'text' else protocol)
    assert samples == [text_sample(source, 1)]
    assert parser.counters.skipped_lines == 1


def test_a_stream_that_starts_mid_frame_resynchronises_at_the_next_sync():
    stream = frames(1, 2, 3)[FRAME_SIZE - 9:]
    samples, parser = decode(stream, 'binary')
    assert samples == [frame_sample(2), frame_sample(3)]
    assert parser.counters.skipped_bytes == 9


def test_detected_names_the_source_of_the_last_sample():
    parser = StreamParser()
    assert parser.detected is None
    parser.feed(frames(1))
    assert parser.detected == 'binary'
    parser.feed(format_i2cdevlib(text_sample('i2cdevlib')))
    assert parser.detected == 'i2cdevlib'
    parser.feed(b'garbage\n')
    assert parser.detected == 'i2cdevlib'


def test_an_unknown_protocol_is_refused():
    with pytest.raises(ValueError, match='protocol'):
        StreamParser('json')
