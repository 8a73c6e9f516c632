"""The accuracy benchmark finds recordings as a user expects and tells the truth about them."""

import math
from pathlib import Path
import sys

BENCH = Path(__file__).resolve().parents[1] / 'bench'
sys.path.insert(0, str(BENCH))

import accuracy  # noqa: E402
import crossval  # noqa: E402
from datasets import DataError, discover, is_uniform, load_all, resampled  # noqa: E402
from minseg_tilt.core.recordings import Recording  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

HEADER = 't_s,gx_rad_s,gy_rad_s,gz_rad_s,ax_m_s2,ay_m_s2,az_m_s2,truth_roll_rad\n'


def write_recording(path: Path, n: int = 50, rate: float = 100.0, angle: float = 0.1) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = [f'{k / rate},0,0,0,0,{9.81 * math.sin(angle)},{9.81 * math.cos(angle)},{angle}'
            for k in range(n)]
    path.write_text(HEADER + '\n'.join(rows) + '\n')
    return path


def test_symlinked_folders_and_upper_case_suffixes_are_found_and_names_stay_distinct(tmp_path):
    data = tmp_path / 'data'
    write_recording(data / 'a' / 'broad' / 'x.csv')
    write_recording(data / 'b' / 'broad' / 'x.CSV')
    write_recording(tmp_path / 'elsewhere' / 'song.csv')
    (data / 'linked').symlink_to(tmp_path / 'elsewhere')
    (data / 'a' / 'loop').symlink_to(data)             # a link back up must end the walk
    (data / 'notes.txt').write_text('not a recording')
    assert [name for name, _ in discover(data)] == ['a/broad/x', 'b/broad/x', 'linked/song']


def test_two_files_that_would_share_a_name_are_refused(tmp_path):
    write_recording(tmp_path / 'broad' / 'x.csv')
    write_recording(tmp_path / 'broad' / 'x.CSV')
    with pytest.raises(DataError, match='both be named broad/x'):
        discover(tmp_path)


@pytest.mark.parametrize('make, message', [
    (lambda d: d / 'missing', 'no such folder'),
    (lambda d: d, 'no recording'),
])
def test_missing_or_empty_data_folder_is_one_line_and_a_nonzero_exit(
        tmp_path, capsys, make, message):
    assert accuracy.main(['--data', str(make(tmp_path)), '--out', str(tmp_path / 'o')]) == 1
    err = capsys.readouterr().err
    assert message in err and err.count('\n') == 1 and 'Traceback' not in err
    assert not (tmp_path / 'o').exists()


def test_a_recording_that_cannot_be_read_is_named_in_one_line(tmp_path):
    (tmp_path / 'bad.csv').write_text('t_s,gx_rad_s\n1,2\n')
    with pytest.raises(DataError, match=r'bad\.csv: missing columns'):
        load_all(tmp_path)


def test_a_recording_with_nothing_to_score_is_refused(tmp_path):
    write_recording(tmp_path / 'short.csv', n=150)     # 1.5 s: all within the settling time
    with pytest.raises(DataError, match=r'short\.csv: no sample would be scored'):
        load_all(tmp_path)
    write_recording(tmp_path / 'short.csv', n=300)
    assert [rec.name for rec in load_all(tmp_path)] == ['short']


def test_resampling_gives_uniform_steps_with_the_signals_and_the_wrapped_truth():
    t = np.array([0.0, 0.01, 0.02, 0.05, 0.06, 0.07])
    truth = np.array([3.10, 3.12, 3.14, -3.12, -3.10, -3.08])   # through ±pi
    gyro = np.column_stack([t * 10.0, np.zeros(6), np.zeros(6)])
    rec = Recording('r', t, gyro, np.tile([0.0, 0.0, 9.81], (6, 1)), truth,
                    {'t_s': t, 'truth_roll_rad': truth})
    out = resampled(rec)
    np.testing.assert_allclose(out.t, np.arange(8) * 0.01, atol=1e-15)
    assert is_uniform(out.t) and not is_uniform(rec.t)
    np.testing.assert_allclose(out.gyro[:, 0], out.t * 10.0, atol=1e-12)
    unwrapped = np.unwrap(truth)
    expected = np.interp(out.t, t, unwrapped)
    np.testing.assert_allclose(np.unwrap(out.truth), expected, atol=1e-12)
    assert np.all(np.abs(out.truth) <= math.pi)
    uniform = Recording('u', out.t, out.gyro, out.accel, out.truth)
    assert resampled(uniform) is uniform


def test_summary_counts_where_each_filter_is_best_and_names_its_worst_recording():
    scores = {'r1': {'kalman': 0.3, 'vqf': 0.4, 'vqf@uniform': 0.1},
              'r2': {'kalman': 0.9, 'vqf': 0.5, 'vqf@uniform': 0.5},
              'r3': {'kalman': 0.2, 'vqf': 0.6, 'vqf@uniform': 0.6}}
    rows = accuracy.summary_rows(scores, ['kalman', 'vqf', 'vqf@uniform'], ['r1', 'r2', 'r3'])
    assert rows['kalman'] == {'median': 0.3, 'best': 2, 'worst': 0.9, 'worst_recording': 'r2'}
    assert rows['vqf']['best'] == 1 and rows['vqf']['worst_recording'] == 'r3'
    table = accuracy.markdown_table(scores, {'kalman': 2e6, 'vqf': 3e6}, ['r1', 'r2', 'r3'])
    assert '| best on (recordings) | 2 | 1 | – |' in table
    assert '| worst recording | 0.900 (r2) | 0.600 (r3) | 0.600 (r3) |' in table


@pytest.mark.parametrize('name, kind', [
    ('broad/01_undisturbed_slow_rotation_A', 'rotation'),
    ('broad/16_undisturbed_fast_translation_B', 'translation'),
    ('broad/21_undisturbed_fast_combined', 'translation'),
    ('broad/32_disturbed_attached_magnet_1cm', 'disturbed'),
    ('song_mpu6050_encoder/roll_slow_first300s', 'song'),
])
def test_recordings_are_grouped_into_the_issue_kinds(name, kind):
    assert crossval.kind(name) == kind


def test_a_rule_is_scored_only_on_what_it_did_not_pick_on():
    # options (rows) by recordings (columns): option 1 would be best on r3 alone
    matrix = np.array([[0.1, 0.2, 0.3, 0.9],
                       [0.5, 0.6, 0.7, 0.1]])
    folds = [np.arange(4) == j for j in range(4)]
    scores, picks = crossval.held_out(matrix, folds, np.ones((2, 4), bool))
    assert picks == [0, 0, 0, 0]       # picked on the other three, option 0 always wins
    np.testing.assert_array_equal(scores, [0.1, 0.2, 0.3, 0.9])   # r3 pays for it
    scores, picks = crossval.held_out(matrix, folds, np.array([[False] * 4, [True] * 4]))
    assert picks == [1, 1, 1, 1]       # a candidate that breaks a constraint is never picked
    np.testing.assert_array_equal(scores, matrix[1])


def test_a_constraint_broken_on_one_recording_only_binds_the_folds_that_train_on_it():
    matrix = np.array([[0.1, 0.2, 0.3, 0.9],
                       [0.5, 0.6, 0.7, 0.1]])
    allowed = np.ones((2, 4), bool)
    allowed[0, 1] = False              # option 0 breaks the constraint on r1 alone
    folds = [np.arange(4) == j for j in range(4)]
    scores, picks = crossval.held_out(matrix, folds, allowed)
    assert picks == [1, 0, 1, 1]       # only the fold that leaves r1 out may take option 0
    np.testing.assert_array_equal(scores, [0.5, 0.2, 0.7, 0.1])


def test_candidates_whose_medians_tie_are_told_apart_by_their_mean_not_their_order():
    # option 1 changes only the first recording, away from the middle: the medians tie
    matrix = np.array([[0.9, 0.4, 0.5, 0.6, 0.7],
                       [0.3, 0.4, 0.5, 0.6, 0.7]])
    allowed = np.ones(matrix.shape, bool)
    assert crossval.pick(matrix, allowed) == 1
    assert crossval.pick(matrix[::-1], allowed) == 0
    allowed[1, 2] = False                  # the better mean breaks a constraint
    assert crossval.pick(matrix, allowed) == 0


@pytest.mark.parametrize('value, best, worse', [
    (0.44, 0.35, False),    # 0.09 more: within the 0.1° margin
    (0.46, 0.35, True),
    (2.25, 2.0, False),     # 12.5 % more, 15 % of 2.0 is 0.3
    (2.31, 2.0, True),
])
def test_worse_than_the_best_peer_means_by_more_than_a_tenth_of_a_degree_or_15_percent(
        value, best, worse):
    assert crossval.is_worse(value, best) is worse


def test_an_output_folder_that_cannot_be_written_is_refused_before_any_work(tmp_path, capsys):
    blocker = tmp_path / 'file'
    blocker.write_text('')
    write_recording(tmp_path / 'data' / 'r.csv', n=300)
    assert accuracy.main(['--data', str(tmp_path / 'data'), '--out', str(blocker / 'o')]) == 1
    err = capsys.readouterr().err
    assert err.startswith('accuracy: cannot create') and err.count('\n') == 1
