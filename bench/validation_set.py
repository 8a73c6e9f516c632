"""
Validation recordings from public datasets, in the CSV format of ../shared/data.

The shared folder holds 17 recordings of two public datasets; the rest of those datasets,
and a third IMU's, is what a default tuned to the 17 has not seen. This script turns their
published files into recordings that ``./run bench accuracy --data DIR`` reads, with the
conventions of shared/data/README.md:

* **BROAD** (github.com/dlaidig/broad, ``data_mat/<trial>.mat``, CC BY 4.0; D. Laidig,
  M. Caruso, A. Cereatti, T. Seel, Data 6(7):72, 2021): gyro and accelerometer as
  recorded, truth_roll = atan2(u_y, u_z) and truth_pitch = asin(−u_x) of the up direction u
  in the IMU frame from the optical quaternion (IMU to ENU), the quaternion and the
  ``movement`` mask; the whole trial. Reproduces the shared BROAD files to their print
  precision.
* **Song** (github.com/ssong47/compute_relative_angle_between_two_IMUs,
  ``MatlabCode/Data/raw_<axis>_<speed>.mat``, MIT; S. Y. Song, Y. Pei,
  E. T. Hsiao-Wecksler, IEEE Sensors Journal, 2022): the IMU on the shaft (IMU 2), rows whose
  time does not advance dropped, deg/s and g in SI units, the axes turned so that the tilt
  axis is x (roll trials: diag(1, −1, −1); pitch trials: x = y, y = −x), the encoder angle
  plus the one mounting constant that makes it agree with atan2(a_y, a_z) on average over
  the window written; from ``--start`` seconds on (the shared files are the first 300 s).
* **RepoIMU T-stick** (github.com/agnieszkaszczesna/RepoIMU, ``TStick/TStick_*.csv``;
  A. Szczęsna et al., ICCVG 2016, LNCS 9972:509–520): a hand-held wand whose gyro clips at
  ±7.4 rad/s in the fast trials, 100 Hz, the optical (Vicon) orientation synchronised with
  it. The optical quaternion (w first) starts at the identity, in a frame whose up direction
  is not given: it is taken from the accelerometer wherever the stick rests (|ω| < 2 °/s,
  | |a| − g | < 0.5 m/s²), turned into that frame, Σ R_k·a_k over those samples (over every
  sample, the sum is off by 2.5–2.9° on the trials that turn about every axis);
  u = R_kᵀ·up is the up direction in the IMU frame; roll and pitch as for BROAD, the whole
  trial.

Usage: ``.venv/bin/python bench/validation_set.py broad|song|repoimu FILE... --out DIR
[--start S]`` (.mat files, RepoIMU's .csv files); paths are relative to the directory it is
typed in.
"""

import argparse
from pathlib import Path
import sys
import warnings

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from minseg_tilt.core.kalman import KalmanParams  # noqa: E402
from minseg_tilt.core.scaling import STANDARD_GRAVITY  # noqa: E402
import numpy as np  # noqa: E402
import scipy.io  # noqa: E402
from scipy.io.matlab import MatReadError  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

SONG_AXES = {   # raw IMU axes → the CSV's, tilt axis x
    'roll': np.diag([1.0, -1.0, -1.0]),
    'pitch': np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
}
COLUMNS = ['t_s', 'gx_rad_s', 'gy_rad_s', 'gz_rad_s', 'ax_m_s2', 'ay_m_s2', 'az_m_s2',
           'truth_roll_rad']
BROAD_COLUMNS = COLUMNS + ['truth_pitch_rad', 'truth_qw', 'truth_qx', 'truth_qy', 'truth_qz',
                           'movement']
REPOIMU_COLUMNS = COLUMNS + ['truth_pitch_rad']
REPOIMU_HEADER_ROWS = 2   # the column groups, then their components
# at rest (the Kalman filter's rest thresholds, VQF's): the accelerometer reads gravity alone
REST_RATE = KalmanParams().rest_gyro_threshold    # rad/s
REST_FORCE = KalmanParams().rest_accel_threshold  # m/s²


def broad_table(mat: dict) -> np.ndarray:
    """
    Return the rows of BROAD_COLUMNS for one BROAD trial (its loaded .mat).

    The trial's variables: imu_gyr (N, 3) rad/s, imu_acc (N, 3) m/s², opt_quat (N, 4) the
    IMU-to-ENU quaternion (w first), sampling_rate Hz, movement (N,) 0 or 1. The rows: t s
    from 0, the sensor columns as recorded, roll and pitch rad, the quaternion with w ≥ 0.
    """
    quat = np.asarray(mat['opt_quat'], dtype=float)
    quat = np.where(quat[:, :1] < 0.0, -quat, quat)   # q and −q are one rotation
    w, x, y, z = quat.T
    # u = R(q)ᵀ·e_z, the ENU up direction in the IMU frame
    ux, uy, uz = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    rate = float(np.ravel(mat['sampling_rate'])[0])
    t = np.arange(len(w)) / rate
    return np.column_stack([t, mat['imu_gyr'], mat['imu_acc'], np.arctan2(uy, uz),
                            np.arcsin(np.clip(-ux, -1.0, 1.0)), w, x, y, z,
                            np.ravel(mat['movement']).astype(float)])


def repoimu_table(table: np.ndarray) -> np.ndarray:
    """
    Return the rows of REPOIMU_COLUMNS for one RepoIMU trial (its numeric rows).

    The columns: time s, the optical quaternion w, x, y, z (IMU to the optical frame),
    accelerometer (3) m/s², gyro (3) rad/s, magnetometer (3, not used). t s from the first
    row.
    """
    t, quat, accel, gyro = table[:, 0], table[:, 1:5], table[:, 5:8], table[:, 8:11]
    known = np.linalg.norm(quat, axis=1) > 0.0   # a zero quaternion: no orientation there
    if not np.any(known):   # TStick_Test01_Static: zeros, no optical orientation
        raise ValueError('it holds no optical orientation (every quaternion is zero)')
    rotation = np.full((len(t), 3, 3), np.nan)   # R(q), IMU to optical frame
    rotation[known] = Rotation.from_quat(quat[known], scalar_first=True).as_matrix()
    with np.errstate(invalid='ignore'):   # NaN rows are not at rest
        rest = ((np.linalg.norm(gyro, axis=1) < REST_RATE)
                & (np.abs(np.linalg.norm(accel, axis=1) - STANDARD_GRAVITY) < REST_FORCE)
                & known)
    up = np.einsum('nij,nj->i', rotation[rest], accel[rest])   # Σ R_k·a_k at rest
    if not np.linalg.norm(up) > 0.0:
        raise ValueError('the stick never rests with an orientation: no up direction to take')
    up /= np.linalg.norm(up)
    ux, uy, uz = np.einsum('nji,j->in', rotation, up)   # u = R_kᵀ·up
    return np.column_stack([t - t[0], gyro, accel, np.arctan2(uy, uz),
                            np.arcsin(np.clip(-ux, -1.0, 1.0))])


def read_repoimu(path: Path) -> np.ndarray:
    """Return the numeric rows of a RepoIMU CSV; ValueError says why it cannot be read."""
    try:
        with warnings.catch_warnings():   # an empty file: said below, in the one line
            warnings.simplefilter('ignore', UserWarning)
            table = np.loadtxt(path, delimiter=';', skiprows=REPOIMU_HEADER_ROWS, ndmin=2,
                               usecols=range(14))
    except (UnicodeDecodeError, ValueError, IndexError) as error:
        raise ValueError(f'not a RepoIMU trial (time;quaternion;acc;gyro;mag rows): {error}'
                         ) from None
    if len(table) == 0:
        raise ValueError('it holds no samples')
    return table


def song_table(mat: dict, axis: str, start: float) -> np.ndarray:
    """Return the rows of COLUMNS for one Song trial from start (s) on; axis roll or pitch."""
    def column(name):
        return np.ravel(mat[name]).astype(float)
    time = column('all_time')   # s
    advancing = np.r_[True, np.diff(time) > 0]
    turn = SONG_AXES[axis]
    gyro = np.radians(np.column_stack([column(f'all_gyro_2_{k}') for k in 'xyz'])) @ turn.T
    accel = STANDARD_GRAVITY * np.column_stack(
        [column(f'all_accel_2_{k}') for k in 'xyz']) @ turn.T
    encoder = np.radians(column('all_encoder'))
    t = np.round(time - time[0], 3)
    keep = advancing & (t >= start)
    if not keep.any():
        raise ValueError(f'no sample from {start:g} s on (the trial lasts {t[-1]:.1f} s)')
    gyro, accel, encoder, t = gyro[keep], accel[keep], encoder[keep], t[keep]
    mounting = np.angle(np.mean(np.exp(1j * (np.arctan2(accel[:, 1], accel[:, 2]) - encoder))))
    return np.column_stack([t - t[0], gyro, accel, encoder + mounting])


def song_axis(path: Path) -> str:
    """Return 'roll' or 'pitch' from a Song file name raw_<axis>_<speed>.mat."""
    for axis in SONG_AXES:
        if path.stem.startswith(f'raw_{axis}_'):
            return axis
    raise ValueError('not a Song tilt trial (raw_roll_*.mat or raw_pitch_*.mat)')


def load(path: Path) -> dict:
    """Return the variables of a MATLAB file; ValueError says why it cannot be read."""
    try:
        return scipy.io.loadmat(str(path))
    except (OSError, MatReadError, NotImplementedError, IndexError, ValueError) as error:
        raise ValueError(f'cannot read it as a MATLAB file: {error}') from None


def convert(dataset: str, path: Path, start: float) -> tuple[str, list[str], np.ndarray]:
    """Return the recording's name, header and rows from a dataset's file."""
    if dataset == 'repoimu':
        return path.stem, REPOIMU_COLUMNS, repoimu_table(read_repoimu(path))
    axis = song_axis(path) if dataset == 'song' else None
    mat = load(path)
    try:
        if axis is None:
            name, header, rows = path.stem, BROAD_COLUMNS, broad_table(mat)
        else:
            name = path.stem.removeprefix('raw_') + (f'_from{start:g}s' if start else '')
            header, rows = COLUMNS, song_table(mat, axis, start)
    except KeyError as error:
        raise ValueError(f'no variable {error} (not a {dataset} trial?)') from None
    except IndexError:
        raise ValueError('it holds no samples') from None
    if len(rows) == 0:
        raise ValueError('it holds no samples')
    return name, header, rows


def write_csv(path: Path, header: list[str], rows: np.ndarray) -> None:
    """Write rows under a header line (10 significant digits)."""
    np.savetxt(path, rows, delimiter=',', header=','.join(header), comments='', fmt='%.10g')


def main(argv: list[str] | None = None) -> int:
    """Convert every file named on the command line; 1 and one line on the first failure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('dataset', choices=('broad', 'song', 'repoimu'))
    parser.add_argument('files', type=Path, nargs='+',
                        help="the dataset's files (.mat; RepoIMU: .csv)")
    parser.add_argument('--out', type=Path, required=True, help='folder for the CSVs')
    parser.add_argument('--start', type=float, default=0.0,
                        help='Song: first second of each trial written (default 0)')
    args = parser.parse_args(argv)
    if args.start and args.dataset != 'song':
        parser.error('--start is for the Song trials (the others are written whole)')
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        print(f'validation_set: cannot make the folder {args.out}: {error}', file=sys.stderr)
        return 1
    for number, path in enumerate(args.files, 1):
        try:
            name, header, rows = convert(args.dataset, path, args.start)
            target = args.out / f'{name}.csv'
            write_csv(target, header, rows)
        except (OSError, ValueError) as error:
            print(f'validation_set: {path}: {error}', file=sys.stderr)
            return 1
        print(f'  [{number}/{len(args.files)}] {target}: {len(rows)} samples, '
              f'{rows[-1, 0]:.1f} s', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
