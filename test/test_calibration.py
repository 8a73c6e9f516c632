"""Calibration: the simulator's biases recovered, moving or bad data refused, YAML that loads."""

import argparse
import io
import math
import os
import pathlib
import subprocess
import sys

from minseg_tilt.calibrate import CalibrateNode, parameters_yaml, run, yaml_double
from minseg_tilt.complementary_estimator import ComplementaryEstimatorNode
from minseg_tilt.core.calibration import (calibrate, CalibrationError, rest_mask,
                                          rest_segments)
from minseg_tilt.core.simulation import (Hold, lab_session, SensorModel, Session, simulate,
                                         still_session, Sway)
from minseg_tilt.driver import DriverNode
from minseg_tilt.gyro_estimator import GyroEstimatorNode
from minseg_tilt.sim import SimNode
import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_harness import wait_for
import yaml

RATE = 100.0
ROOT = pathlib.Path(__file__).resolve().parents[1]


def measure(recording, **limits):
    model = recording.model
    return calibrate(recording.t, recording.gyro, recording.accel,
                     gyro_counts_per_unit=model.gyro_scale,
                     accel_counts_per_unit=model.accel_scale, **limits)


@pytest.mark.parametrize('gyro_bias,offsets', [(70, (0, 120, -200)), (-35, (40, -300, 150))])
def test_still_data_gives_the_simulated_bias_and_offsets_within_the_noise(gyro_bias, offsets):
    model = SensorModel(gyro_bias_counts=(gyro_bias, 0, 0), accel_offset_counts=offsets)
    recording = simulate(still_session(5.0), RATE, model, seed=3)
    result = measure(recording)
    n = len(recording)
    gyro_sigma = model.gyro_noise_std(RATE, with_quantisation=True)
    accel_sigma = model.accel_noise_std(RATE, with_quantisation=True)
    # the mean of n samples is within 4 standard errors of the truth
    assert abs(result.gyro_bias[0] - model.gyro_bias[0]) < 4 * gyro_sigma / math.sqrt(n)
    np.testing.assert_allclose(result.accel_offset, model.accel_offset,
                               atol=4 * accel_sigma / math.sqrt(n))
    np.testing.assert_allclose(result.gyro_noise, gyro_sigma, rtol=0.15)
    np.testing.assert_allclose(result.accel_noise, accel_sigma, rtol=0.15)
    assert result.parameters() == {'gyro_bias': result.gyro_bias[0],
                                   'accel_bias_y': result.accel_offset[1],
                                   'accel_bias_z': result.accel_offset[2]}


def test_a_robot_that_tilts_is_refused_as_moved():
    session = Session('nudged', (Hold('still', 3.0), Sway('nudge', 2.0, 0.1, 1.0, 0.5)))
    with pytest.raises(CalibrationError, match='moved'):
        measure(simulate(session, RATE))


def test_saturated_readings_are_refused():
    recording = simulate(lab_session(), RATE)
    with pytest.raises(CalibrationError, match='saturated'):
        measure(recording)


def test_too_few_samples_are_refused():
    with pytest.raises(CalibrationError, match='only 50 samples'):
        measure(simulate(still_session(0.5), RATE))


def test_a_robot_standing_up_is_refused_as_not_flat():
    with pytest.raises(CalibrationError, match='not lying flat'):
        measure(simulate(still_session(3.0, angle=-math.pi / 2), RATE))


def test_rest_detection_finds_the_holds_of_the_lab_session():
    session = lab_session()
    recording = simulate(session, RATE)
    segments = rest_segments(rest_mask(recording.t, recording.gyro, recording.accel))
    found = [(recording.t[a], recording.t[b - 1]) for a, b in segments]
    holds = [(start, end) for name, start, end in session.timeline()
             if name in ('flat', 'standing', 'tipped') and end - start >= 2.0]
    # every long hold is found (inside it), and nothing outside the holds is at rest
    for start, end in holds:
        assert any(a <= start + 0.5 and b >= end - 0.5 for a, b in found), (start, end)
    still = [(start, end) for name, start, end in session.timeline()
             if name in ('flat', 'standing', 'tipped')]
    for a, b in found:
        assert any(start - 0.3 <= a and b <= end + 0.3 for start, end in still), (a, b)


def test_yaml_doubles_always_carry_a_decimal_point():
    assert yaml_double(1e-05) == '1.0e-05'
    assert yaml_double(0.0) == '0.0'
    assert yaml_double(-0.25) == '-0.25'
    assert yaml.safe_load(yaml_double(1e-05)) == 1e-05


def test_the_written_yaml_loads_into_an_estimator_node(ros, tmp_path):
    result = measure(simulate(still_session(3.0), RATE))
    path = tmp_path / 'calibration.yaml'
    path.write_text(parameters_yaml(result, 'a header\nof two lines'))
    node = ros.start(GyroEstimatorNode, cli_args=['--ros-args', '--params-file', str(path)])
    for name, value in result.parameters().items():
        assert node.get_parameter(name).value == value
    assert node.estimator.params.gyro_bias == result.gyro_bias[0]


def options(tmp_path, **overrides):
    values = {'duration': 1.5, 'wait': 5.0, 'output': str(tmp_path / 'cal.yaml'),
              'no_apply': False, 'gyro_full_scale': 250, 'accel_full_scale': 4, 'min_samples': 100}
    values.update(overrides)
    return argparse.Namespace(**values)


def test_calibrate_sets_the_running_estimators_and_writes_the_params_file(ros, tmp_path):
    link = str(tmp_path / 'minseg')
    gyro = ros.start(GyroEstimatorNode)
    complementary = ros.start(ComplementaryEstimatorNode)
    driver = ros.start(DriverNode, parameter_overrides=[
        Parameter('port', value=link), Parameter('reconnect_period', value=0.1)])
    ros.start(SimNode, parameter_overrides=[
        Parameter('rate', value=RATE), Parameter('session', value='still'),
        Parameter('link', value=link), Parameter('gyro_bias_counts', value=70)])
    assert wait_for(lambda: driver.connected)
    node = ros.start(CalibrateNode)
    out = io.StringIO()
    assert run(node, options(tmp_path), out) == 0
    text = out.getvalue()
    written = yaml.safe_load((tmp_path / 'cal.yaml').read_text())['/**']['ros__parameters']
    # 70 counts of bias, 120 and -200 counts of offset; noise of 6.5 counts over ~150 samples
    model = SensorModel()
    assert abs(written['gyro_bias'] * model.gyro_scale - 70.0) < 3.0
    assert abs(written['accel_bias_y'] * model.accel_scale - 120.0) < 10.0
    assert abs(written['accel_bias_z'] * model.accel_scale + 200.0) < 10.0
    for estimator in (gyro, complementary):
        assert estimator.estimator.params.gyro_bias == written['gyro_bias']
        assert estimator.estimator.params.accel_bias_z == written['accel_bias_z']
        assert f'/{estimator.get_name()}: gyro_bias 0.000000 -> ' in text
    assert 'counts' in text and 'rad/s' in text
    assert '/driver' not in text


def test_calibrate_with_no_data_refuses_and_changes_nothing(ros, tmp_path):
    gyro = ros.start(GyroEstimatorNode)
    node = ros.start(CalibrateNode)
    out = io.StringIO()
    assert run(node, options(tmp_path, duration=0.3, wait=0.3), out) == 1
    assert 'refused: only 0 samples' in out.getvalue()
    assert gyro.estimator.params.gyro_bias == 0.0
    assert not (tmp_path / 'cal.yaml').exists()


def run_command(*args: str, timeout: float = 60.0, cwd=ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'minseg_tilt.calibrate', *args], cwd=cwd,
                          env={**os.environ, 'PYTHONPATH': str(ROOT)}, capture_output=True,
                          text=True, timeout=timeout)


def test_the_command_measures_the_simulated_minseg_and_writes_the_file(ros, tmp_path):
    link = str(tmp_path / 'minseg')
    gyro = ros.start(GyroEstimatorNode)
    driver = ros.start(DriverNode, parameter_overrides=[
        Parameter('port', value=link), Parameter('reconnect_period', value=0.1)])
    ros.start(SimNode, parameter_overrides=[
        Parameter('rate', value=RATE), Parameter('session', value='still'),
        Parameter('link', value=link)])
    assert wait_for(lambda: driver.connected)
    output = tmp_path / 'cal.yaml'
    result = run_command('--duration', '1.5', '-o', str(output), '--ros-args',
                         '--log-level', 'warn')
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'gyro x bias' in result.stdout and '/gyro_estimator: gyro_bias' in result.stdout
    written = yaml.safe_load(output.read_text())['/**']['ros__parameters']
    assert abs(written['gyro_bias'] * SensorModel().gyro_scale - 70.0) < 3.0
    assert gyro.estimator.params.gyro_bias == written['gyro_bias']


def test_the_command_with_nothing_to_listen_to_exits_1_with_the_reason(tmp_path):
    result = run_command('--duration', '0.3', '--wait', '0.3', '-o', str(tmp_path / 'cal.yaml'))
    assert result.returncode == 1
    assert 'refused: only 0 samples arrived' in result.stdout
    assert 'Traceback' not in result.stderr
    assert not (tmp_path / 'cal.yaml').exists()


@pytest.mark.parametrize('options, message', [
    (['--duration', 'inf'], '--duration must be a positive number of seconds, got inf'),
    (['--duration', '0'], '--duration must be a positive number of seconds, got 0.0'),
    (['--wait', 'nan'], '--wait must be 0 or more seconds, got nan'),
    (['-o', 'no_such_folder/cal.yaml'], '--output no_such_folder/cal.yaml: cannot write in'),
])
def test_options_it_cannot_honour_are_refused_before_listening(tmp_path, options, message):
    result = run_command(*options, cwd=tmp_path)
    assert result.returncode == 2
    assert message in result.stderr and 'Traceback' not in result.stderr
    assert 'listening' not in result.stdout
