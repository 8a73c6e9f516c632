"""bench/validation_set.py turns the public datasets' MATLAB files into readable recordings."""

import math
from pathlib import Path
import sys

BENCH = Path(__file__).resolve().parents[1] / 'bench'
sys.path.insert(0, str(BENCH))

from minseg_tilt.core.recordings import load_recording  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import scipy.io  # noqa: E402
import validation_set  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / 'shared' / 'data'


def roll_quaternion(roll: np.ndarray, pitch: float) -> np.ndarray:
    """Return w, x, y, z of R = R_y(pitch)·R_x(roll) (IMU to ENU), one row per angle."""
    cr, sr, cp, sp = np.cos(roll / 2), np.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    return np.column_stack([cp * cr, cp * sr, sp * cr, -sp * sr])


def test_a_broad_trial_gets_the_roll_and_pitch_of_its_optical_quaternion(tmp_path):
    roll = np.linspace(-0.5, 0.5, 40)
    n = len(roll)
    mat = {'imu_gyr': np.zeros((n, 3)), 'imu_acc': np.tile([0.0, 0.0, 9.81], (n, 1)),
           'opt_quat': roll_quaternion(roll, 0.2), 'sampling_rate': np.array([[200.0]]),
           'movement': np.ones((n, 1), dtype=np.uint8)}
    scipy.io.savemat(tmp_path / '99_trial.mat', mat)
    assert validation_set.main(['broad', str(tmp_path / '99_trial.mat'),
                                '--out', str(tmp_path / 'out')]) == 0
    rec = load_recording(tmp_path / 'out' / '99_trial.csv')
    np.testing.assert_allclose(rec.truth, roll, atol=1e-9)
    np.testing.assert_allclose(rec.columns['truth_pitch_rad'], 0.2, atol=1e-9)
    np.testing.assert_allclose(rec.t[:2], [0.0, 0.005])


def song_mat(path: Path, encoder_deg: np.ndarray, mounting_deg: float) -> None:
    """Write a Song-like raw file: a roll sweep seen by IMU 2 in its raw axes, in g and deg/s."""
    n = len(encoder_deg)
    tilt = np.radians(encoder_deg + mounting_deg)
    time = 12.0 + 0.01 * np.arange(n)
    time[5] = time[4]   # a repeated row, as the logger wrote them
    columns = {'all_time': time, 'all_encoder': encoder_deg,
               'all_gyro_2_x': np.gradient(encoder_deg, 0.01), 'all_gyro_2_y': np.zeros(n),
               'all_gyro_2_z': np.zeros(n), 'all_accel_2_x': np.zeros(n),
               # raw y and z point the other way: the roll trials' axes are diag(1, −1, −1)
               'all_accel_2_y': -np.sin(tilt), 'all_accel_2_z': -np.cos(tilt)}
    scipy.io.savemat(path, {k: v[:, None] for k, v in columns.items()})


def test_a_song_trial_is_turned_to_tilt_about_x_and_its_encoder_mounted_on_the_accelerometer(
        tmp_path):
    encoder = np.linspace(-60.0, 80.0, 1000)
    song_mat(tmp_path / 'raw_roll_slow.mat', encoder, mounting_deg=-30.0)
    assert validation_set.main(['song', str(tmp_path / 'raw_roll_slow.mat'), '--start', '2',
                                '--out', str(tmp_path / 'out')]) == 0
    rec = load_recording(tmp_path / 'out' / 'roll_slow_from2s.csv')
    assert rec.t[0] == 0.0 and len(rec) == 800       # from 2 s on; the repeated row is before
    np.testing.assert_allclose(rec.truth, np.arctan2(rec.accel[:, 1], rec.accel[:, 2]),
                               atol=1e-9)
    np.testing.assert_allclose(rec.gyro[:, 0], np.radians(np.gradient(encoder, 0.01))[200:],
                               rtol=1e-9)


def test_a_pitch_trial_takes_raw_y_as_x_and_drops_its_repeated_row(tmp_path):
    encoder = np.linspace(0.0, 10.0, 20)
    song_mat(tmp_path / 'raw_pitch_slow.mat', encoder, mounting_deg=0.0)
    assert validation_set.main(['song', str(tmp_path / 'raw_pitch_slow.mat'),
                                '--out', str(tmp_path)]) == 0
    rec = load_recording(tmp_path / 'pitch_slow.csv')
    assert len(rec) == 19
    raw_rate = np.radians(np.gradient(encoder, 0.01))
    kept = np.r_[0:5, 6:20]
    # x = raw y (0 here), y = −raw x, z = raw z
    np.testing.assert_allclose(rec.gyro[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(rec.gyro[:, 1], -raw_rate[kept], rtol=1e-9)
    np.testing.assert_allclose(rec.accel[:, 2], -9.80665 * np.cos(np.radians(encoder[kept])),
                               rtol=1e-9)


@pytest.mark.parametrize('problem, message', [
    ('missing', 'cannot read it as a MATLAB file'),
    ('not a mat file', 'cannot read it as a MATLAB file'),
    ('cut short', 'cannot read it as a MATLAB file'),
    ('no encoder', "no variable 'all_encoder'"),
    ('start past the end', 'no sample from 60 s on'),
])
def test_a_file_it_cannot_convert_is_named_in_one_line(tmp_path, capsys, problem, message):
    path = tmp_path / 'raw_roll_slow.mat'
    if problem == 'not a mat file':
        path.write_text('t_s,gx_rad_s\n0,0\n')
    elif problem != 'missing':
        song_mat(path, np.linspace(0.0, 10.0, 20), mounting_deg=0.0)
    if problem == 'cut short':
        path.write_bytes(path.read_bytes()[:100])
    if problem == 'no encoder':
        mat = {k: v for k, v in scipy.io.loadmat(path).items()
               if not k.startswith('__') and k != 'all_encoder'}
        scipy.io.savemat(path, mat)
    start = ['--start', '60'] if problem == 'start past the end' else []
    assert validation_set.main(['song', str(path), '--out', str(tmp_path / 'out'), *start]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and str(path) in err


def test_a_file_that_is_no_tilt_trial_is_refused_in_one_line(tmp_path, capsys):
    song_mat(tmp_path / 'raw_yaw_slow.mat', np.linspace(0.0, 10.0, 20), mounting_deg=0.0)
    assert validation_set.main(['song', str(tmp_path / 'raw_yaw_slow.mat'),
                                '--out', str(tmp_path)]) == 1
    assert 'not a Song tilt trial' in capsys.readouterr().err


def repoimu_csv(path: Path, roll: np.ndarray, world_tilt: float, pitch: float = 0.0,
                zero_rows: int = 0) -> np.ndarray:
    """
    Write a RepoIMU-like trial and return its up direction u (N, 3) in the IMU frame.

    The wand turns by R = R_y(pitch)·R_x(roll) (rad) from the optical frame, whose up
    direction is tilted by world_tilt (rad) about x: u = R_x(−roll)·R_y(−pitch)·up. The
    first zero_rows have no optical orientation (a zero quaternion, as RepoIMU writes it).
    """
    n = len(roll)
    quat = roll_quaternion(roll, pitch)
    quat[:zero_rows] = 0.0
    # R_y(−pitch)·(0, sin w, cos w), then R_x(−roll) of that
    a, b, c = -math.sin(pitch) * math.cos(world_tilt), math.sin(world_tilt), \
        math.cos(pitch) * math.cos(world_tilt)
    up = np.column_stack([np.full(n, a), np.cos(roll) * b + np.sin(roll) * c,
                          -np.sin(roll) * b + np.cos(roll) * c])
    gyro = np.column_stack([np.gradient(roll, 0.01), np.zeros(n), np.zeros(n)])
    rows = np.column_stack([0.08 + 0.01 * np.arange(n), quat, 9.81 * up, gyro, np.zeros((n, 3))])
    lines = ['Time (s);Vicon Orientation;;;;IMU Acceleration;;;IMU Gyroscope;;;'
             'IMU Magnetometer;;;', ';W;X;Y;Z;X;Y;Z;X;Y;Z;X;Y;Z;']
    lines += [';'.join(f'{v:.10g}' for v in row) + ';' for row in rows]
    path.write_text('\n'.join(lines) + '\n')
    return up


@pytest.mark.parametrize('world_tilt, pitch', [(0.05, 0.0), (0.0, 0.3), (-0.1, -0.2)])
def test_a_repoimu_trial_finds_the_up_direction_of_its_optical_frame(tmp_path, world_tilt,
                                                                     pitch):
    roll = 0.8 * np.sin(np.linspace(0.0, 6.0, 600))
    up = repoimu_csv(tmp_path / 'TStick_Test99_Trial1.csv', roll, world_tilt, pitch,
                     zero_rows=3)
    assert validation_set.main(['repoimu', str(tmp_path / 'TStick_Test99_Trial1.csv'),
                                '--out', str(tmp_path / 'out')]) == 0
    rec = load_recording(tmp_path / 'out' / 'TStick_Test99_Trial1.csv')
    assert np.all(np.isnan(rec.truth[:3]))   # no orientation there: no truth either
    np.testing.assert_allclose(rec.truth[3:], np.arctan2(up[3:, 1], up[3:, 2]), atol=1e-7)
    np.testing.assert_allclose(rec.columns['truth_pitch_rad'][3:], np.arcsin(-up[3:, 0]),
                               atol=1e-7)
    if world_tilt == 0.0:
        np.testing.assert_allclose(rec.columns['truth_pitch_rad'][3:], pitch, atol=1e-7)
    np.testing.assert_allclose(rec.t[:2], [0.0, 0.01])


@pytest.mark.parametrize('problem, message', [
    ('no orientation', 'no optical orientation'),
    ('not numbers', 'not a RepoIMU trial'),
    ('no rows', 'it holds no samples'),
    ('no gravity', 'no up direction'),
])
def test_a_repoimu_file_it_cannot_convert_is_named_in_one_line(
        tmp_path, capsys, problem, message):
    path = tmp_path / 'TStick_Test01_Static.csv'
    unknown = 50 if problem == 'no orientation' else 0
    repoimu_csv(path, np.zeros(50), world_tilt=0.0, zero_rows=unknown)
    lines = path.read_text().splitlines()
    if problem == 'not numbers':
        lines[10] = lines[10].replace('.', ',', 3)   # a decimal comma, as in some RepoIMU rows
    elif problem == 'no rows':
        lines = lines[:2]
    elif problem == 'no gravity':   # a free fall: the specific force is zero throughout
        lines = lines[:2] + [';'.join(f.split(';')[:5] + ['0'] * 3 + f.split(';')[8:])
                             for f in lines[2:]]
    path.write_text('\n'.join(lines) + '\n')
    assert validation_set.main(['repoimu', str(path), '--out', str(tmp_path / 'out')]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and str(path) in err


@pytest.mark.skipif(not (DATA / 'broad').is_dir(), reason=f'{DATA} is not here')
def test_the_broad_conversion_reproduces_the_shared_file_it_came_from(tmp_path):
    shared = load_recording(DATA / 'broad' / '10_undisturbed_slow_translation_A.csv')
    q = np.column_stack([shared.columns[f'truth_q{k}'] for k in 'wxyz'])
    q[::2] *= -1.0   # the sign a quaternion is stored with does not matter
    mat = {'imu_gyr': shared.gyro, 'imu_acc': shared.accel, 'opt_quat': q,
           'sampling_rate': np.array([[285.714]]),
           'movement': shared.columns['movement'][:, None]}
    table = validation_set.broad_table(mat)
    for i, name in enumerate(validation_set.BROAD_COLUMNS[1:], 1):
        np.testing.assert_allclose(table[:, i], shared.columns[name], atol=1e-6, err_msg=name)
