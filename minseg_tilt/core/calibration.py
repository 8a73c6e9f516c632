"""
Still-robot calibration: rest detection, gyro bias, accelerometer offsets, noise levels.

The lab measures these by eye from scope plots (Task 2: gyro bias, Task 3: noise, Task 11:
accelerometer offsets). Here they come from samples of a robot lying still and flat with
the battery holder down, where the gyro should read 0 rad/s and the accelerometer
(a_x, a_y, a_z) = (0, 0, g) m/s² in the MinSeg body frame.

Rest is judged in short windows: a window is at rest when the spread of every gyro and
accelerometer axis stays below thresholds far above the MPU-6050's noise, its mean rate is
close to the recording's median rate (the bias, when the robot is mostly still), and
| |a| − g | stays small (no sustained acceleration).
"""

from dataclasses import dataclass
import math

from minseg_tilt.core.scaling import INT16_MAX, INT16_MIN, STANDARD_GRAVITY
from minseg_tilt.core.timing import finite_samples
import numpy as np


@dataclass(frozen=True)
class RestCriteria:
    """Thresholds of the rest detector, in the units the fields name."""

    window: float = 0.25            # s, length of the windows the spreads are taken over
    max_rate_std: float = 0.02      # rad/s (1.1 °/s); the MPU-6050's noise is ~0.001 rad/s
    max_rate_offset: float = 0.05   # rad/s (2.9 °/s), window mean rate minus the median rate
    max_accel_std: float = 0.2      # m/s², per axis; the noise is ~0.04 m/s²
    max_gravity_error: float = 1.5  # m/s², | |a| − g | of a window's mean (offsets included)


@dataclass(frozen=True)
class CalibrationLimits:
    """What a usable calibration recording needs."""

    min_samples: int = 100
    max_tilt: float = math.radians(10.0)  # rad; flatter than this counts as lying flat
    rest: RestCriteria = RestCriteria()


@dataclass(frozen=True)
class Calibration:
    """
    What a still, flat recording measured.

    Biases in rad/s and offsets in m/s² are what the estimators subtract (parameters
    ``gyro_bias``, ``accel_bias_y``, ``accel_bias_z``); the noise levels are one sample's
    standard deviation, per axis (x, y, z).
    """

    samples: int
    duration: float                          # s
    gyro_bias: tuple[float, float, float]     # rad/s
    gyro_noise: tuple[float, float, float]    # rad/s
    accel_offset: tuple[float, float, float]  # m/s², reading minus (0, 0, g)
    accel_noise: tuple[float, float, float]   # m/s²
    tilt: float                               # rad, atan2(a_y, a_z) of the mean reading

    def parameters(self) -> dict[str, float]:
        """Return the estimator parameters this calibration sets."""
        return {'gyro_bias': self.gyro_bias[0], 'accel_bias_y': self.accel_offset[1],
                'accel_bias_z': self.accel_offset[2]}


class CalibrationError(ValueError):
    """The recording cannot give a calibration; the message says why."""


def window_length(t: np.ndarray, window: float) -> int:
    """Return the number of samples spanning ``window`` s at the median rate of stamps t (s)."""
    if len(t) < 2:
        return 1
    dt = float(np.median(np.diff(t)))
    return max(2, int(round(window / dt))) if dt > 0.0 else 2


def _rolling(values: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Return the mean and standard deviation of each full window of n samples."""
    windows = np.lib.stride_tricks.sliding_window_view(values, n, axis=0)
    return windows.mean(axis=-1), windows.std(axis=-1)


def rest_mask(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
              criteria: RestCriteria = RestCriteria()) -> np.ndarray:
    """
    Return a boolean mask of the samples at rest (t in s, gyro rad/s, accel m/s², (N, 3)).

    A sample is at rest when every window of ``criteria.window`` s containing it is: each
    gyro and accelerometer axis's standard deviation under the thresholds, the mean rate
    within ``max_rate_offset`` of the median rate, and | mean |a| − g | small.
    """
    t = np.asarray(t, dtype=float)
    gyro = np.asarray(gyro, dtype=float)
    accel = np.asarray(accel, dtype=float)
    n_samples = len(t)
    n = window_length(t, criteria.window)
    if n_samples < n:
        return np.zeros(n_samples, dtype=bool)
    rate_mean, rate_std = _rolling(gyro, n)
    _, accel_std = _rolling(accel, n)
    magnitude_mean, _ = _rolling(np.linalg.norm(accel, axis=1), n)
    with np.errstate(invalid='ignore'):
        rate_offset = np.abs(rate_mean - np.nanmedian(gyro, axis=0))
        quiet = ((rate_std <= criteria.max_rate_std).all(axis=1)
                 & (rate_offset <= criteria.max_rate_offset).all(axis=1)
                 & (accel_std <= criteria.max_accel_std).all(axis=1)
                 & (np.abs(magnitude_mean - STANDARD_GRAVITY) <= criteria.max_gravity_error))
    # a sample is at rest when no window covering it is loud
    loud = np.convolve((~quiet).astype(int), np.ones(n, dtype=int))
    return loud == 0


def rest_segments(mask: np.ndarray) -> list[tuple[int, int]]:
    """Return the (start, stop) index ranges where ``mask`` is true, stop exclusive."""
    padded = np.concatenate(([False], np.asarray(mask, dtype=bool), [False]))
    edges = np.flatnonzero(np.diff(padded.astype(int)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def saturated_samples(counts: np.ndarray) -> np.ndarray:
    """Return a mask of the rows of raw counts (N, k) with any axis at the int16 limits."""
    counts = np.asarray(counts)
    return ((counts <= INT16_MIN) | (counts >= INT16_MAX)).any(axis=1)


def to_counts(values: np.ndarray, counts_per_unit: float) -> np.ndarray:
    """Return SI readings (rad/s or m/s²) as the raw counts they were scaled from."""
    return np.rint(np.asarray(values, dtype=float) * counts_per_unit)


def calibrate(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray, *,
              gyro_counts_per_unit: float, accel_counts_per_unit: float,
              limits: CalibrationLimits = CalibrationLimits()) -> Calibration:
    """
    Measure the gyro bias, accelerometer offsets and noise of a still, flat robot.

    t in s, gyro in rad/s, accel in m/s², (N, 3) in the body frame; the scale factors
    (counts per rad/s and per m/s²) find saturated readings. Raise CalibrationError when
    there are too few samples, a reading is saturated, the robot moved or is not flat.
    """
    t = np.asarray(t, dtype=float)
    gyro = np.asarray(gyro, dtype=float)
    accel = np.asarray(accel, dtype=float)
    if len(t) < limits.min_samples:
        raise CalibrationError(
            f'only {len(t)} samples arrived, at least {limits.min_samples} are needed: '
            'is the driver running and the board streaming?')
    finite = finite_samples(t, gyro, accel)
    if not finite.all():
        raise CalibrationError(f'{int((~finite).sum())} samples have non-finite values')
    saturated = saturated_samples(np.hstack((to_counts(gyro, gyro_counts_per_unit),
                                             to_counts(accel, accel_counts_per_unit))))
    if saturated.any():
        first = int(np.flatnonzero(saturated)[0])
        raise CalibrationError(
            f'{int(saturated.sum())} samples are saturated (first at t = {t[first] - t[0]:.2f} s):'
            ' the readings hit the full scale, so the robot was not still')
    moving = ~rest_mask(t, gyro, accel, limits.rest)
    if moving.any():
        first = int(np.flatnonzero(moving)[0])
        raise CalibrationError(
            f'the robot moved: {int(moving.sum())} of {len(t)} samples are not at rest '
            f'(first at t = {t[first] - t[0]:.2f} s; at rest, over {limits.rest.window:g} s, '
            f'each gyro axis spreads under {limits.rest.max_rate_std:g} rad/s and stays within '
            f'{limits.rest.max_rate_offset:g} rad/s of its median, each accelerometer axis '
            f'spreads under {limits.rest.max_accel_std:g} m/s² and | |a| - g | is under '
            f'{limits.rest.max_gravity_error:g} m/s²); keep it still and try again')
    mean_accel = accel.mean(axis=0)
    tilt = math.atan2(mean_accel[1], mean_accel[2])
    if abs(tilt) > limits.max_tilt:
        raise CalibrationError(
            f'the robot is not lying flat: tilt {math.degrees(tilt):.1f} deg (limit '
            f'{math.degrees(limits.max_tilt):.0f} deg); lay it flat, battery holder down')
    expected = np.array([0.0, 0.0, STANDARD_GRAVITY])  # lab Task 11: a_y -> 0, a_z -> 1 g
    return Calibration(
        samples=len(t), duration=float(t[-1] - t[0]),
        gyro_bias=tuple(float(v) for v in gyro.mean(axis=0)),
        gyro_noise=tuple(float(v) for v in gyro.std(axis=0, ddof=1)),
        accel_offset=tuple(float(v) for v in mean_accel - expected),
        accel_noise=tuple(float(v) for v in accel.std(axis=0, ddof=1)),
        tilt=tilt)
