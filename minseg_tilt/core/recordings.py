"""
Recorded IMU data with reference tilt angles, and the benchmark's scoring convention.

A recording is a CSV file with a header row (shared/data/README.md): ``t_s`` (s), gyro
``gx_rad_s, gy_rad_s, gz_rad_s`` (rad/s), specific force ``ax_m_s2, ay_m_s2, az_m_s2`` (m/s²),
the reference tilt ``truth_roll_rad`` (rad, atan2(u_y, u_z) of the true up vector), and
optionally ``truth_pitch_rad`` (rad) and ``movement`` (0/1). ``nan`` marks a missing value.
"""

from dataclasses import dataclass, field
import math
from pathlib import Path

import numpy as np

GYRO_COLUMNS = ('gx_rad_s', 'gy_rad_s', 'gz_rad_s')
ACCEL_COLUMNS = ('ax_m_s2', 'ay_m_s2', 'az_m_s2')
TRUTH_COLUMN = 'truth_roll_rad'
PITCH_COLUMN = 'truth_pitch_rad'
MOVEMENT_COLUMN = 'movement'

SETTLE_TIME = 2.0  # s at the start of a recording that is not scored
MAX_PITCH = math.radians(20.0)  # rad; tilt about x is scored only while |pitch| is below


@dataclass
class Recording:
    """One recording: sample times, sensor readings and the reference tilt."""

    name: str
    t: np.ndarray          # (N,) s
    gyro: np.ndarray       # (N, 3) rad/s
    accel: np.ndarray      # (N, 3) m/s²
    truth: np.ndarray      # (N,) rad, nan where the reference is missing
    columns: dict[str, np.ndarray] = field(default_factory=dict)  # every column by name

    def __len__(self) -> int:
        """Return the number of samples."""
        return len(self.t)

    def score_mask(self) -> np.ndarray:
        """Return the boolean mask of the samples that are scored."""
        return score_mask(self.t, self.truth, self.columns.get(PITCH_COLUMN),
                          self.columns.get(MOVEMENT_COLUMN))


def load_recording(path: str | Path, name: str | None = None) -> Recording:
    """Load a recording CSV; the name defaults to '<folder>/<file stem>'."""
    path = Path(path)
    with path.open() as stream:
        header = stream.readline().strip().split(',')
    data = np.loadtxt(path, delimiter=',', skiprows=1, ndmin=2)
    if data.shape[1] != len(header):
        raise ValueError(f'{path}: {data.shape[1]} values per row, {len(header)} columns')
    columns = {key: data[:, i] for i, key in enumerate(header)}
    missing = [key for key in ('t_s', *GYRO_COLUMNS, *ACCEL_COLUMNS, TRUTH_COLUMN)
               if key not in columns]
    if missing:
        raise ValueError(f'{path}: missing columns {missing}')
    return Recording(
        name=name if name is not None else f'{path.parent.name}/{path.stem}',
        t=columns['t_s'],
        gyro=np.column_stack([columns[key] for key in GYRO_COLUMNS]),
        accel=np.column_stack([columns[key] for key in ACCEL_COLUMNS]),
        truth=columns[TRUTH_COLUMN],
        columns=columns)


def find_recordings(folder: str | Path) -> list[Path]:
    """Return every recording CSV under folder, sorted by path."""
    return sorted(Path(folder).rglob('*.csv'))


def wrapped_error(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Return estimate - truth wrapped to [-pi, pi] (radians)."""
    e = np.asarray(estimate, dtype=float) - np.asarray(truth, dtype=float)
    return np.arctan2(np.sin(e), np.cos(e))


def score_mask(t: np.ndarray, truth: np.ndarray, pitch: np.ndarray | None = None,
               movement: np.ndarray | None = None) -> np.ndarray:
    """
    Return the samples scored: truth finite, after the first 2 s, BROAD's motion window.

    Where a movement column exists only movement == 1 counts, and where a pitch column exists
    only |pitch| < 20° counts (tilt about x is ill defined at large pitch).
    """
    t = np.asarray(t, dtype=float)
    mask = np.isfinite(truth) & (t >= t[0] + SETTLE_TIME) if len(t) else np.zeros(0, bool)
    if movement is not None:
        mask &= movement == 1
    if pitch is not None:
        with np.errstate(invalid='ignore'):
            mask &= np.abs(pitch) < MAX_PITCH
    return mask


def rms_error_deg(estimate: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> float:
    """
    Return the RMS of the wrapped error in degrees over the samples in mask.

    A nan estimate on a scored sample makes the score nan: a sample is never dropped silently.
    """
    if not np.any(mask):
        return math.nan
    e = wrapped_error(np.asarray(estimate)[mask], np.asarray(truth)[mask])
    return math.degrees(math.sqrt(float(np.mean(e * e))))


def score(recording: Recording, estimate: np.ndarray) -> float:
    """Return the RMS tilt error in degrees of estimate (radians) on a recording."""
    return rms_error_deg(estimate, recording.truth, recording.score_mask())
