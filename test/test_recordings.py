"""Tests of the recording loader and the benchmark's scoring convention."""

import math
from pathlib import Path

from minseg_tilt.core.recordings import find_recordings, load_recording, rms_error_deg
from minseg_tilt.core.recordings import score, score_mask, wrapped_error
import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[2] / 'shared' / 'data'
HEADER = 't_s,gx_rad_s,gy_rad_s,gz_rad_s,ax_m_s2,ay_m_s2,az_m_s2,truth_roll_rad'


def write_csv(path, header, rows):
    path.write_text(header + '\n' + '\n'.join(','.join(str(v) for v in row) for row in rows)
                    + '\n')
    return path


def test_load_recording_reads_columns_and_nan(tmp_path):
    path = write_csv(tmp_path / 'rec.csv', HEADER, [
        [0.0, 0.1, 0.2, 0.3, 1.0, 2.0, 9.0, 'nan'],
        [0.01, 0.4, 0.5, 0.6, 1.5, 2.5, 9.5, -0.25]])
    rec = load_recording(path)
    assert rec.name == f'{tmp_path.name}/rec'
    assert len(rec) == 2
    np.testing.assert_array_equal(rec.t, [0.0, 0.01])
    np.testing.assert_array_equal(rec.gyro, [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    np.testing.assert_array_equal(rec.accel, [[1.0, 2.0, 9.0], [1.5, 2.5, 9.5]])
    assert math.isnan(rec.truth[0]) and rec.truth[1] == -0.25


def test_load_recording_rejects_missing_columns(tmp_path):
    path = write_csv(tmp_path / 'bad.csv', 't_s,gx_rad_s', [[0.0, 0.1]])
    with pytest.raises(ValueError, match='missing columns'):
        load_recording(path)


def test_wrapped_error_takes_the_short_way_round():
    np.testing.assert_allclose(wrapped_error([math.pi - 0.1], [-math.pi + 0.1]), [-0.2])
    np.testing.assert_allclose(wrapped_error([0.3], [0.1]), [0.2])


@pytest.mark.parametrize('pitch, movement, expected', [
    (None, None, [False, False, True, True, False]),
    ([0.0, 0.0, 0.0, 0.5, 0.0], None, [False, False, True, False, False]),
    (None, [1, 1, 0, 1, 1], [False, False, False, True, False]),
])
def test_score_mask_keeps_finite_truth_after_settling_and_in_window(pitch, movement, expected):
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    truth = np.array([0.0, 0.0, 0.0, 0.0, np.nan])
    pitch = None if pitch is None else np.array(pitch)
    movement = None if movement is None else np.array(movement)
    np.testing.assert_array_equal(score_mask(t, truth, pitch, movement), expected)


def test_rms_error_deg_is_rms_of_wrapped_error_in_degrees():
    truth = np.zeros(4)
    estimate = np.radians([1.0, -1.0, 3.0, -3.0]) + np.array([2 * math.pi, 0, 0, -2 * math.pi])
    assert rms_error_deg(estimate, truth, np.ones(4, bool)) == pytest.approx(math.sqrt(5.0))


def test_rms_error_deg_is_nan_for_a_missing_estimate_or_empty_mask():
    assert math.isnan(rms_error_deg(np.array([np.nan, 0.0]), np.zeros(2), np.ones(2, bool)))
    assert math.isnan(rms_error_deg(np.zeros(2), np.zeros(2), np.zeros(2, bool)))


def test_score_applies_broad_pitch_and_movement_columns(tmp_path):
    header = HEADER + ',truth_pitch_rad,movement'
    rows = [[0.5 * k, 0, 0, 0, 0, 0, 9.8, 0.0, 0.0, 1] for k in range(10)]
    rows[6][-2] = 0.5   # pitch too large: not scored
    rows[7][-1] = 0     # rest phase: not scored
    rec = load_recording(write_csv(tmp_path / 'b.csv', header, rows))
    estimate = np.zeros(10)
    estimate[6] = estimate[7] = 1.0   # errors only where not scored
    estimate[:4] = 1.0                # and in the first 2 s
    assert score(rec, estimate) == 0.0
    estimate[8] = math.radians(3.0)
    assert score(rec, estimate) == pytest.approx(3.0 / math.sqrt(4))


def test_shared_recordings_load_with_scored_samples():
    paths = find_recordings(DATA)
    if not paths:
        pytest.skip('no shared recordings on this machine')
    for path in paths:
        rec = load_recording(path)
        assert rec.gyro.shape == rec.accel.shape == (len(rec), 3)
        assert rec.score_mask().sum() > 1000
