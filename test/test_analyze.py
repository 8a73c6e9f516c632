"""``analyze``: the lab's measurements from bags and CSVs, replay = live, clear input errors."""

import dataclasses
import io
import json
import math
import pathlib

from live_session import ALPHA, GYRO_BIAS, record_live_session, TOPICS
from matplotlib import image
from minseg_tilt.analyze import align_by_order, main, parse_arguments, run
from minseg_tilt.core.analysis import (analyze, ESTIMATORS, make_params, params_from_ros_yaml,
                                       REFERENCE_LABEL, SessionData)
from minseg_tilt.core.estimators import EstimatorParams
from minseg_tilt.core.recordings import load_recording, score
from minseg_tilt.core.simulation import lab_session, SensorModel, simulate
from minseg_tilt.record import BagWriter
import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64
from test_bag_recovery import write_session
import yaml

ROOT = pathlib.Path(__file__).resolve().parents[1]
RATE = 100.0
MODEL = SensorModel()
DEG = math.pi / 180.0


def lab_data(seconds: float = 60.0) -> SessionData:
    recording = simulate(lab_session(), RATE)
    n = int(seconds * RATE)
    return SessionData('sim', recording.t[:n], recording.gyro[:n], recording.accel[:n],
                       recording.truth[:n])


def imu_message(t: float, gyro, accel) -> Imu:
    msg = Imu()
    msg.header.stamp.sec = int(t)
    msg.header.stamp.nanosec = int(round((t - int(t)) * 1e9))
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = map(float, gyro)
    a = msg.linear_acceleration
    a.x, a.y, a.z = map(float, accel)
    return msg


def write_bag(path: pathlib.Path, storage: str, data: SessionData, topics=('imu', 'truth'),
              start: float = 1000.0) -> None:
    """Write simulated samples as a bag, the truth received right after each sample."""
    bag = BagWriter(path, storage)
    if 'imu' in topics:
        bag.add_topic('/imu/data_raw', 'sensor_msgs/msg/Imu')
    if 'truth' in topics:
        bag.add_topic('/tilt/truth', 'std_msgs/msg/Float64')
    for k, t in enumerate(data.t):
        stamp_ns = int((start + t) * 1e9)
        if 'imu' in topics:
            bag.write('/imu/data_raw', stamp_ns, serialize_message(
                imu_message(start + t, data.gyro[k], data.accel[k])))
        if 'truth' in topics:
            bag.write('/tilt/truth', stamp_ns + 20_000, serialize_message(
                Float64(data=float(data.truth[k]))))
    bag.close()


def analyse(*args: str) -> tuple[int, str]:
    lines = []

    class Out:
        def write(self, text):
            lines.append(text)

        def flush(self):
            pass
    code = run(parse_arguments(list(args)), Out())
    return code, ''.join(lines)


def assert_real_png(path: pathlib.Path) -> None:
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert path.stat().st_size > 10_000
    pixels = image.imread(path)
    assert pixels.shape[0] > 300 and pixels.shape[1] > 500
    assert pixels[..., :3].std() > 0.05  # not a blank canvas


def test_the_lab_session_gives_the_simulated_bias_offsets_and_drift():
    result = analyze(lab_data(), {'gyro': EstimatorParams(gyro_bias=0.005)})
    bias = MODEL.gyro_bias[0]
    assert abs(result.still.gyro_bias[0] - bias) * MODEL.gyro_scale < 1.0  # counts
    assert abs(result.still.gyro_noise[0] - MODEL.gyro_noise_std(RATE, with_quantisation=True)
               ) < 0.1 * MODEL.gyro_noise_std(RATE)
    offset_y, offset_z, flat_parts = result.offsets
    assert flat_parts == 2
    assert abs(offset_y * MODEL.accel_scale - 120.0) < 3.0
    assert abs(offset_z * MODEL.accel_scale + 200.0) < 3.0
    # Task 5: 70 counts = 0.534 deg/s, so 1 deg in 1.87 s; 1 deg / (bias - 0.005) with 0.005
    assert result.drift.time_to_1deg == pytest.approx(DEG / bias, rel=0.02)
    assert result.drift.measured_time == pytest.approx(DEG / bias, rel=0.1)
    assert result.drift.residual_time == pytest.approx(DEG / (bias - 0.005), rel=0.05)


def test_the_alpha_sweep_scores_each_alpha_and_names_the_best():
    data = lab_data(40.0)
    result = analyze(data, {'complementary': EstimatorParams()}, [0.5, 0.9, 0.98])
    assert [p.alpha for p in result.sweep] == [0.5, 0.9, 0.98]
    assert result.best.rms_deg == min(p.rms_deg for p in result.sweep)
    assert result.sweep[1].time_constant == pytest.approx(0.9 * 0.01 / 0.1)
    assert result.sweep[2].rms_deg == pytest.approx(result.rms_deg['complementary'])


def test_align_by_order_survives_jitter_and_a_lost_message():
    reference = np.arange(200) * 10_000_000
    jitter = np.where(np.arange(200) % 3 == 0, 7_000_000, 1_000_000)
    times = reference + jitter
    values = np.arange(200, dtype=float)
    np.testing.assert_array_equal(align_by_order(reference, times, values), values)
    lost = np.delete(np.arange(200), 120)
    aligned = align_by_order(reference, times[lost], values[lost])
    # a lost message shifts the offset after it; the running median may blank a few samples
    # around the loss, but never matches a sample to another's value
    finite = np.isfinite(aligned)
    np.testing.assert_array_equal(aligned[finite], np.arange(200)[finite])
    assert finite.sum() >= 190


def test_a_bag_of_simulated_samples_reproduces_the_estimates_and_the_truth(tmp_path):
    data = lab_data(15.0)
    write_bag(tmp_path / 'bag', 'sqlite3', data)
    code, text = analyse(str(tmp_path / 'bag'), '--out', str(tmp_path / 'out'), '--json',
                         '--no-plots')
    report = json.loads(text)
    assert code == 0
    assert report['samples'] == len(data.t)
    aligned = load_recording(tmp_path / 'out' / 'aligned.csv')
    np.testing.assert_array_equal(aligned.truth, data.truth)
    expected = ESTIMATORS['complementary'][0].batch(
        data.t + 1000.0, data.gyro, data.accel, EstimatorParams())
    np.testing.assert_allclose(aligned.columns['complementary_rad'], expected, atol=1e-7)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_analyze_reproduces_a_live_session_and_finds_the_bias(ros, tmp_path, storage):
    record_live_session(ros, tmp_path / 'bag', storage)
    out = tmp_path / 'out'
    code, text = analyse(str(tmp_path / 'bag'), '--out', str(out), '--json',
                         '-p', f'gyro_bias:={GYRO_BIAS}', '-p', f'alpha:={ALPHA}',
                         '--alpha', '0.5,0.9,0.98')
    assert code == 0
    report = json.loads(text)
    for name in ('gyro', 'accel', 'complementary'):
        agreement = report['recorded_vs_replayed'][name]
        assert agreement['matches'], (name, agreement)
        assert agreement['late_samples'] == 0
        assert agreement['max_difference_rad'] < 1e-9
    assert report['parameters']['complementary']['alpha'] == ALPHA
    assert report['parameters']['gyro']['gyro_bias'] == GYRO_BIAS
    rows = {row['quantity']: row for row in report['measurements']}
    # the sim's 70 counts of bias, found to the noise of ~200 still samples
    assert abs(rows['gyro bias x']['counts'] - 70.0) < 2.0
    assert rows['gyro bias x']['unit'] == 'rad/s'
    drift_rate = rows['gyro drift rate (no bias compensation)']
    assert drift_rate['value'] == pytest.approx(math.degrees(MODEL.gyro_bias[0]), rel=0.03)
    assert drift_rate['unit'] == 'deg/s'
    residual = rows[f'time to drift 1 deg with gyro_bias {GYRO_BIAS:.6g} rad/s']['value']
    assert residual == pytest.approx(DEG / (MODEL.gyro_bias[0] - GYRO_BIAS), rel=0.05)
    assert report['best_alpha'] in (0.5, 0.9, 0.98)
    assert set(report['rms_error_deg']) >= {'gyro', 'accel', 'complementary'}
    assert all(math.isfinite(v) for v in report['rms_error_deg'].values())
    plots = [pathlib.Path(p) for p in report['outputs']['plots']]
    assert [p.name for p in plots] == ['estimates.png', 'errors.png', 'alpha_sweep.png']
    for plot in plots:
        assert_real_png(plot)
    aligned = load_recording(out / 'aligned.csv')
    recorded = aligned.columns['recorded_complementary_rad']
    np.testing.assert_allclose(recorded, aligned.columns['complementary_rad'], atol=1e-9)
    # the aligned CSV is itself a recording the --csv path reads
    code, text = analyse('--csv', str(out / 'aligned.csv'), '--out', str(tmp_path / 'again'),
                         '-p', f'gyro_bias:={GYRO_BIAS}', '-p', f'alpha:={ALPHA}')
    assert code == 0
    assert 'gyro bias x' in text and 'RMS error complementary (replayed)' in text


def test_the_params_file_gives_each_estimator_its_section(tmp_path):
    data = lab_data(12.0)
    write_bag(tmp_path / 'bag', 'mcap', data)
    code, text = analyse(str(tmp_path / 'bag'), '--out', str(tmp_path / 'out'), '--json',
                         '--no-plots', '--params-file', str(ROOT / 'config' / 'minseg_tilt.yaml'))
    report = json.loads(text)
    assert report['parameters']['complementary']['alpha'] == 0.9
    assert report['parameters']['gyro']['gyro_bias'] == pytest.approx(70 / 131.072 * DEG)
    assert report['parameters']['kalman'] == vars(
        make_params('kalman', {'gyro_bias': 70 / 131.072 * DEG}))
    assert 'minseg_tilt.yaml' in report['parameters_from']


def failure(capsys, *args: str) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(list(args))
    assert exit_info.value.code == 1
    stderr = capsys.readouterr().err
    assert 'Traceback' not in stderr
    return stderr


def test_a_bag_without_imu_names_the_missing_topic(tmp_path, capsys):
    write_bag(tmp_path / 'bag', 'mcap', lab_data(1.0), topics=('truth',))
    message = failure(capsys, str(tmp_path / 'bag'), '--out', str(tmp_path / 'out'))
    assert 'no /imu/data_raw topic' in message and '/tilt/truth (std_msgs/msg/Float64)' in message


def test_things_that_are_not_bags_say_so(tmp_path, capsys):
    (tmp_path / 'notes.txt').write_text('not a bag\n')
    (tmp_path / 'empty').mkdir()
    assert 'not a rosbag2' in failure(capsys, str(tmp_path / 'notes.txt'))
    assert 'not a rosbag2' in failure(capsys, str(tmp_path / 'empty'))
    assert 'no such file or folder' in failure(capsys, str(tmp_path / 'missing'))


def test_a_csv_that_is_not_a_recording_says_what_is_missing(tmp_path, capsys):
    (tmp_path / 'bad.csv').write_text('t_s,gx_rad_s\n0.0,0.1\n')
    assert 'missing columns' in failure(capsys, '--csv', str(tmp_path / 'bad.csv'))


@pytest.mark.parametrize('sections', [
    ('complementary_estimator', '/**'), ('/**', 'complementary_estimator'),
    ('/complementary_estimator', '/**'), ('/**', '/complementary_estimator'),
])
def test_the_params_file_sections_apply_in_file_order_as_ros_applies_them(tmp_path, sections):
    path = tmp_path / 'params.yaml'
    path.write_text(''.join(f'{key}:\n  ros__parameters:\n    alpha: {value}\n'
                            for key, value in zip(sections, (0.5, 0.7))))
    context = Context()
    rclpy.init(context=context, args=['analyze', '--ros-args', '--params-file', str(path)])
    try:
        node = Node('complementary_estimator', context=context,
                    automatically_declare_parameters_from_overrides=True)
        applied = node.get_parameter('alpha').value
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    ours = params_from_ros_yaml(yaml.safe_load(path.read_text()))['complementary']['alpha']
    assert ours == applied == 0.7


def test_a_later_params_file_overrides_an_earlier_one(tmp_path):
    data = lab_data(3.0)
    write_bag(tmp_path / 'bag', 'mcap', data)
    calibration = tmp_path / 'calibration.yaml'
    calibration.write_text('/**:\n  ros__parameters:\n    gyro_bias: 0.0091\n'
                           '    accel_bias_y: 0.14\n')
    code, text = analyse(str(tmp_path / 'bag'), '--out', str(tmp_path / 'out'), '--json',
                         '--no-plots', '--params-file', str(ROOT / 'config' / 'minseg_tilt.yaml'),
                         '--params-file', str(calibration), '-p', 'accel_bias_y:=0.15')
    parameters = json.loads(text)['parameters']
    assert parameters['complementary']['alpha'] == 0.9
    assert parameters['complementary']['gyro_bias'] == 0.0091
    assert parameters['accel']['accel_bias_y'] == 0.15


def test_a_csv_is_scored_by_the_recording_convention_movement_and_pitch(tmp_path):
    data = lab_data(20.0)
    movement = (data.t >= 10.0).astype(float)
    header = 't_s,gx_rad_s,gy_rad_s,gz_rad_s,ax_m_s2,ay_m_s2,az_m_s2,truth_roll_rad,movement'
    table = np.column_stack((data.t, data.gyro, data.accel, data.truth, movement))
    np.savetxt(tmp_path / 'rec.csv', table, delimiter=',', header=header, comments='')
    code, text = analyse('--csv', str(tmp_path / 'rec.csv'), '--out', str(tmp_path / 'out'),
                         '--json', '--no-plots')
    recording = load_recording(tmp_path / 'rec.csv')
    estimate = ESTIMATORS['accel'][0].batch(recording.t, recording.gyro, recording.accel)
    assert json.loads(text)['rms_error_deg']['accel'] == pytest.approx(
        score(recording, estimate), rel=1e-12)
    assert score(recording, estimate) != pytest.approx(
        analyze(data, {'accel': EstimatorParams()}).rms_deg['accel'], rel=1e-3)


def calibrated_params() -> dict:
    """Return every estimator's parameters with the lab's calibration of the simulated board."""
    calibration = {'gyro_bias': MODEL.gyro_bias[0], 'accel_bias_y': MODEL.accel_offset[1],
                   'accel_bias_z': MODEL.accel_offset[2]}
    return {name: make_params(name, calibration) for name in ESTIMATORS}


@pytest.mark.parametrize('rate', [25.0, RATE])   # the lab's Ts = 0.04 s, and 100 Hz
def test_without_truth_the_lab_estimators_rank_as_against_the_truth_and_score_within_20_percent(
        rate):
    recording = simulate(lab_session(), rate)
    data = SessionData('sim', recording.t, recording.gyro, recording.accel, recording.truth)
    params = calibrated_params()
    with_truth = analyze(data, params)
    blind = analyze(dataclasses.replace(data, truth=np.full(len(data.t), np.nan)), params)
    assert not blind.has_truth and with_truth.has_truth
    lab = ('gyro', 'accel', 'complementary')
    assert (sorted(lab, key=blind.reference_rms_deg.get)
            == sorted(lab, key=with_truth.rms_deg.get))
    for name in lab:
        assert blind.reference_rms_deg[name] == pytest.approx(with_truth.rms_deg[name],
                                                              rel=0.2), name
    # the reference is the same with or without a truth, and beats the causal filter
    np.testing.assert_array_equal(blind.reference.smoothed.tilt,
                                  with_truth.reference.smoothed.tilt)
    assert with_truth.reference.rms_deg < with_truth.rms_deg['kalman']
    assert 0.8 < with_truth.reference.within_two_sigma <= 1.0


def test_a_bag_without_truth_is_scored_against_the_smoothed_reference_and_says_so(tmp_path):
    data = lab_data(30.0)
    write_bag(tmp_path / 'bag', 'mcap', data, topics=('imu',))
    out = tmp_path / 'out'
    code, text = analyse(str(tmp_path / 'bag'), '--out', str(out), '--json',
                         '--alpha', '0.5,0.9,0.98')
    assert code == 0
    report = json.loads(text)
    reference = report['smoothed_reference']
    assert reference['label'] == REFERENCE_LABEL
    assert 0.0 < reference['rms_sigma_deg'] < 5.0
    assert reference['rms_error_deg'] is None and reference['within_two_sigma'] is None
    assert all(v is None for v in report['rms_error_deg'].values())
    against = report['rms_error_vs_smoothed_reference_deg']
    assert set(against) == set(ESTIMATORS)
    assert all(math.isfinite(v) and v > 0.0 for v in against.values())
    sweep = report['alpha_sweep']
    assert [p['alpha'] for p in sweep] == [0.5, 0.9, 0.98]
    assert all(p['rms_error_deg'] is None for p in sweep)
    scores = [p['rms_error_vs_smoothed_reference_deg'] for p in sweep]
    assert report['best_alpha'] == sweep[scores.index(min(scores))]['alpha']
    assert report['best_alpha_scored'] == REFERENCE_LABEL
    rows = {row['quantity']: row for row in report['measurements']}
    assert rows['RMS error complementary vs smoothed ref']['lab'].endswith(
        'not a measured truth')
    assert rows['smoothed reference RMS sigma']['value'] == reference['rms_sigma_deg']
    for plot in report['outputs']['plots']:
        assert_real_png(pathlib.Path(plot))
    aligned = load_recording(out / 'aligned.csv')
    assert np.all(np.isfinite(aligned.columns['smoothed_rad']))
    assert np.all(aligned.columns['smoothed_std_rad'] > 0.0)
    code, text = analyse(str(tmp_path / 'bag'), '--out', str(out), '--no-plots',
                         '--alpha', '0.9,0.98')
    assert f'RMS errors are {REFERENCE_LABEL}' in text
    assert 'RMS error kalman vs smoothed ref' in text
    assert f'deg RMS {REFERENCE_LABEL}' in text.splitlines()[-2]   # the best alpha


def test_with_truth_both_scores_are_reported(tmp_path):
    data = lab_data(20.0)
    write_bag(tmp_path / 'bag', 'sqlite3', data)
    code, text = analyse(str(tmp_path / 'bag'), '--out', str(tmp_path / 'out'), '--json',
                         '--no-plots', '--alpha', '0.9')
    report = json.loads(text)
    assert all(math.isfinite(v) for v in report['rms_error_deg'].values())
    assert all(math.isfinite(v)
               for v in report['rms_error_vs_smoothed_reference_deg'].values())
    assert report['smoothed_reference']['rms_error_deg'] > 0.0
    assert 0.0 <= report['smoothed_reference']['within_two_sigma'] <= 1.0
    assert report['best_alpha_scored'] == 'against the truth'
    point = report['alpha_sweep'][0]
    assert point['rms_error_deg'] is not None
    assert point['rms_error_vs_smoothed_reference_deg'] is not None


def test_a_live_session_recorded_without_truth_is_scored_against_the_smoothed_reference(
        ros, tmp_path):
    record_live_session(ros, tmp_path / 'bag', 'mcap',
                        tuple(t for t in TOPICS if t != '/tilt/truth'))
    code, text = analyse(str(tmp_path / 'bag'), '--out', str(tmp_path / 'out'), '--no-plots',
                         '-p', f'gyro_bias:={GYRO_BIAS}', '-p', f'alpha:={ALPHA}',
                         '--alpha', '0.5,0.9,0.98')
    assert code == 0
    assert f'RMS errors are {REFERENCE_LABEL}' in text
    rows = {line[:52].strip(): line[52:].split() for line in text.splitlines()}
    for name in ESTIMATORS:
        value = float(rows[f'RMS error {name} vs smoothed ref'][0])
        assert math.isfinite(value) and value >= 0.0
    for alpha in ('0.5', '0.9', '0.98'):
        assert math.isfinite(float(rows[f'RMS error compl., alpha {alpha} vs smoothed ref'][0]))
    assert 'RMS error gyro (replayed)' not in text
    assert any(line.startswith('best alpha: ') and REFERENCE_LABEL in line
               for line in text.splitlines())
    assert 'recorded tilt/complementary vs replay: match' in text


def test_analyze_dot_in_a_bag_folder_names_the_output_after_that_folder(tmp_path, monkeypatch):
    write_session(tmp_path / 'session_7', 'mcap', 300)
    monkeypatch.chdir(tmp_path / 'session_7')
    out = io.StringIO()
    assert run(parse_arguments(['.', '--no-plots']), out=out) == 0
    assert (tmp_path / 'session_7' / 'analysis_session_7' / 'aligned.csv').is_file()
    assert 'wrote analysis_session_7/aligned.csv' in out.getvalue()


def test_the_default_output_is_named_as_the_bag_was_typed_not_after_a_links_target(
        tmp_path, monkeypatch):
    write_session(tmp_path / 'rosbag2_2026_12_15', 'mcap', 300)
    (tmp_path / 'latest').symlink_to('rosbag2_2026_12_15')
    monkeypatch.chdir(tmp_path)
    out = io.StringIO()
    assert run(parse_arguments(['latest', '--no-plots']), out=out) == 0
    assert (tmp_path / 'analysis_latest' / 'aligned.csv').is_file()
