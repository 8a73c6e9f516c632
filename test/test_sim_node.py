"""The ``sim`` node in-process: frames on its pseudo-terminal, the truth on tilt/truth."""

import os
import time

from minseg_tilt.core.protocol import StreamParser
from minseg_tilt.core.simulation import lab_session, SensorModel, simulate, still_session
from minseg_tilt.sim import SimNode
import pytest
from rclpy.parameter import Parameter
from ros_harness import wait_for
import serial
from std_msgs.msg import Float64
from std_srvs.srv import SetBool

RATE = 50.0


def _overrides(**values) -> list[Parameter]:
    return [Parameter(name, value=value) for name, value in values.items()]


def _read_samples(port: serial.Serial, parser: StreamParser, count: int, timeout=10.0):
    samples = []
    deadline = time.monotonic() + timeout
    while len(samples) < count and time.monotonic() < deadline:
        samples += parser.feed(port.read(256))
    return samples


def test_frames_on_the_pty_are_the_simulated_samples(ros):
    node = ros.start(SimNode, parameter_overrides=_overrides(rate=RATE, seed=5))
    expected = simulate(lab_session(), RATE, SensorModel(), seed=5)
    with serial.Serial(node.device_path, timeout=0.2) as port:
        samples = _read_samples(port, StreamParser('binary'), 20)
    assert len(samples) >= 20
    seqs = [sample.seq for sample in samples]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    for sample in samples:
        assert sample.accel + sample.gyro == tuple(int(c) for c in expected.counts[sample.seq])
        assert sample.t_us == expected.t_us[sample.seq]


def test_truth_is_published_for_every_written_sample(ros):
    truth = ros.collect(Float64, 'tilt/truth')
    node = ros.start(SimNode, parameter_overrides=_overrides(rate=RATE))
    assert wait_for(lambda: len(truth) >= 20)
    written = node.samples_written
    assert len(truth) <= written
    expected = simulate(lab_session(), RATE).truth
    assert [msg.data for msg in truth[:20]] == pytest.approx(list(expected[:20]))


@pytest.mark.parametrize('protocol', ['csv', 'i2cdevlib'])
def test_text_protocols_carry_the_same_counts(ros, protocol):
    node = ros.start(SimNode, parameter_overrides=_overrides(rate=RATE, protocol=protocol))
    expected = [tuple(int(c) for c in row) for row in simulate(lab_session(), RATE).counts]
    with serial.Serial(node.device_path, timeout=0.2) as port:
        samples = _read_samples(port, StreamParser(protocol), 10)
    assert len(samples) >= 10
    assert {sample.source for sample in samples} == {protocol}
    samples = samples[1:]  # the first line may have been cut when the port opened
    counts = [sample.accel + sample.gyro for sample in samples]
    first = expected.index(counts[0])
    assert counts == expected[first:first + len(counts)]
    if protocol == 'csv':
        assert [s.t_us for s in samples] == [round((first + i) * 1e6 / RATE)
                                             for i in range(len(samples))]


def test_link_names_the_device_and_unplug_replug_work_through_it(ros, tmp_path):
    link = str(tmp_path / 'ttyMINSEG')
    node = ros.start(SimNode, parameter_overrides=_overrides(rate=RATE, link=link))
    assert os.path.realpath(link) == os.path.realpath(node.device_path)
    port = serial.Serial(link, timeout=0.2)
    try:
        assert _read_samples(port, StreamParser('binary'), 3)
        response = ros.call(SetBool, '/sim/unplug', SetBool.Request(data=True))
        assert response.success
        assert not os.path.lexists(link)
        try:
            leftover = port.read(4096)
            data = port.read(1)
        except serial.SerialException:
            data = b''
        assert data == b'', leftover
    finally:
        port.close()
    response = ros.call(SetBool, '/sim/unplug', SetBool.Request(data=False))
    assert response.success
    assert os.path.realpath(link) == os.path.realpath(node.device_path)
    with serial.Serial(link, timeout=0.2) as port:
        assert len(_read_samples(port, StreamParser('binary'), 3)) >= 3


def test_without_loop_the_session_ends_and_streaming_stops(ros):
    truth = ros.collect(Float64, 'tilt/truth')
    node = ros.start(SimNode, parameter_overrides=_overrides(
        rate=RATE, session='still', still_duration=0.5, loop=False))
    assert node.finished.wait(timeout=10.0)
    assert node.samples_written == len(simulate(still_session(0.5), RATE)) == 25
    assert wait_for(lambda: len(truth) > 0)
    time.sleep(0.2)
    assert node.samples_written == 25


def test_gyro_bias_and_offsets_come_from_the_parameters(ros):
    node = ros.start(SimNode, parameter_overrides=_overrides(
        rate=RATE, session='still', gyro_bias_counts=-300, accel_offset_x_counts=500,
        accel_offset_y_counts=0, accel_offset_z_counts=0))
    with serial.Serial(node.device_path, timeout=0.2) as port:
        samples = _read_samples(port, StreamParser('binary'), 25)
    assert len(samples) >= 25
    mean = [sum(values) / len(samples) for values in zip(*(s.accel + s.gyro for s in samples))]
    assert mean == pytest.approx([500, 0, 8192, -300, 0, 0], abs=15)


@pytest.mark.parametrize('values', [{'protocol': 'xml'}, {'session': 'walk'}])
def test_an_unknown_choice_refuses_to_start(ros, values):
    with pytest.raises(ValueError, match=next(iter(values))):
        SimNode(context=ros.context, parameter_overrides=_overrides(**values))
