"""
The complementary filter of lab eq. 3.2 with opt-in options beyond the lab.

θc(k) = (1 − α(k))·θa(k) + α(k)·(θc(k−1) + dt·(ω(k) − b)), with every option off giving the
lab's filter exactly (constant α). Each option has its own switch:

* ``time_constant`` τ > 0 (s): α(k) = τ/(τ + dt(k)), so a change of sample rate keeps the
  filter's time constant instead of retuning it;
* ``accel_gating``: the accelerometer weight 1 − α is divided by 1 + (| |a| − g |/g_w)²,
  so it falls while the robot accelerates (Task 8); g_w = ``gating_acceleration`` (m/s²);
* ``saturation``: on a sample with a gyro axis at its full scale (Task 7) the clipped rate
  is not integrated: θc(k) = θa(k).

θa enters through the wrapped innovation: it is taken on the branch within ±pi of the
prediction θc(k−1) + dt·(ω(k) − b), so a tap that flips θa across ±pi costs nothing (the
lab's filter counts turns between consecutive θa and can slip a turn there). The recursion
is linear with coefficients from the data only; the batch solves it exactly as a banded
system (:func:`minseg_tilt.core.kalman.linear_recursion`), checks every sample's branch
against its prediction and re-solves from the first sample on the wrong branch.
"""

from collections.abc import Sequence
import dataclasses
import math

from minseg_tilt.core.estimators import _TiltEstimator, accel_angle, TWO_PI, wrap_angle
from minseg_tilt.core.kalman import linear_recursion, MPU6050_GYRO_FULL_SCALE
from minseg_tilt.core.kalman import SATURATION_FRACTION
from minseg_tilt.core.scaling import STANDARD_GRAVITY
from minseg_tilt.core.timing import classify_steps, is_finite, Step
import numpy as np

_BLOCK = 2048  # samples solved at once before their branches are checked

OPTION_RANGES = {
    'gyro_bias': (-35.0, 35.0),            # rad/s
    'accel_bias_y': (-160.0, 160.0),       # m/s²
    'accel_bias_z': (-160.0, 160.0),       # m/s²
    'alpha': (0.0, 1.0),
    'time_constant': (0.0, 1000.0),        # s; 0 = use alpha
    'gating_acceleration': (1e-6, 100.0),  # m/s²
    'gyro_full_scale': (0.0, 100.0),       # rad/s
    'sample_time': (0.0, 10.0),            # s
    'max_gap': (0.001, 3600.0),            # s
}


@dataclasses.dataclass(frozen=True)
class ComplementaryOptions:
    """Tuning of the complementary filter with options; the defaults are lab eq. 3.2."""

    gyro_bias: float = 0.0           # rad/s, subtracted from the x rate
    accel_bias_y: float = 0.0        # m/s²
    accel_bias_z: float = 0.0        # m/s²
    alpha: float = 0.98              # eq. 3.2's constant, used while time_constant is 0
    time_constant: float = 0.0       # s, τ; > 0 gives α = τ/(τ + dt)
    accel_gating: bool = False       # weight the accelerometer down while accelerating
    gating_acceleration: float = 1.0  # m/s², g_w
    saturation: bool = False         # do not integrate a clipped gyro rate
    gyro_full_scale: float = MPU6050_GYRO_FULL_SCALE  # rad/s, the clipping level
    gravity: float = STANDARD_GRAVITY  # m/s²
    sample_time: float = 0.0         # s; 0 = dt from the stamps
    max_gap: float = 0.5             # s

    def __post_init__(self) -> None:
        for name, (low, high) in OPTION_RANGES.items():
            value = getattr(self, name)
            if not (low <= value <= high):
                raise ValueError(f'{name} must be in [{low}, {high}], got {value}')


def blend(steps: np.ndarray, dt: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
          o: ComplementaryOptions) -> np.ndarray:
    """Return α(k) for every sample; 0 where the filter re-seeds on θa."""
    if o.time_constant > 0.0:
        alpha = o.time_constant / (o.time_constant + dt)
    else:
        alpha = np.full(len(dt), o.alpha)
    if o.accel_gating:
        a = accel - np.array([0.0, o.accel_bias_y, o.accel_bias_z])
        excess = (np.sqrt(np.einsum('ij,ij->i', a, a)) - o.gravity) / o.gating_acceleration
        alpha = 1.0 - (1.0 - alpha) / (1.0 + excess * excess)
    if o.saturation and o.gyro_full_scale > 0.0:
        clipped = np.any(np.abs(gyro) >= o.gyro_full_scale * SATURATION_FRACTION, axis=1)
        alpha = np.where(clipped, 0.0, alpha)
    return np.where(steps == Step.OK, alpha, 0.0)


class OptionComplementaryFilter(_TiltEstimator):
    """
    Lab eq. 3.2 with the options of :class:`ComplementaryOptions`.

    Seeded with θa on the first sample and after a gap; θa is unwrapped across ±pi as in
    :class:`minseg_tilt.core.estimators.ComplementaryFilter`; the output is wrapped.
    """

    def __init__(self, params: ComplementaryOptions | None = None) -> None:
        super().__init__(params if params is not None else ComplementaryOptions())

    def reset(self) -> None:
        """Restart the filter: the next sample seeds it with its θa."""
        super().reset()
        self._angle = 0.0

    def update(self, t: float, gyro: Sequence[float], accel: Sequence[float]) -> float | None:
        """Filter one sample (gyro rad/s, accel m/s², x y z); return θc (rad) or None."""
        if not is_finite(*gyro, *accel):
            self.skipped.nonfinite += 1
            return None
        if not self._usable_accel(t, accel):
            return None
        step = self._step(t)
        if step is None:
            return None
        kind, dt = step
        o = self.params
        theta_a = accel_angle(accel[1], accel[2], o.accel_bias_y, o.accel_bias_z)
        alpha = float(blend(np.array([kind]), np.array([dt]), np.array([gyro], dtype=float),
                            np.array([accel], dtype=float), o)[0])
        increment = dt * (gyro[0] - o.gyro_bias)
        turns = 0.0 if kind != Step.OK else _turns(theta_a, self._angle + increment)
        drive = (1.0 - alpha) * (theta_a + TWO_PI * turns) + alpha * increment
        self._angle = alpha * self._angle + drive
        return wrap_angle(self._angle)

    @classmethod
    def batch(cls, t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
              params: ComplementaryOptions | None = None) -> np.ndarray:
        """Return θc (rad) for every sample, NaN where skipped; see :meth:`update`."""
        o = params if params is not None else ComplementaryOptions()
        t = np.asarray(t, dtype=float)
        gyro = np.asarray(gyro, dtype=float)
        accel = np.asarray(accel, dtype=float)
        out = np.full(len(t), np.nan)
        a_y, a_z = accel[:, 1], accel[:, 2]
        finite = np.isfinite(t) & np.all(np.isfinite(gyro), 1) & np.all(np.isfinite(accel), 1)
        zero = ((a_y == 0.0) & (a_z == 0.0)) | ((a_y == o.accel_bias_y) & (a_z == o.accel_bias_z))
        used = np.flatnonzero(finite & ~zero)
        steps, dt = classify_steps(t[used], o.sample_time, o.max_gap)
        kept_mask = steps <= Step.RESTART
        kept = used[kept_mask]
        steps, dt = steps[kept_mask], dt[kept_mask]
        theta_a = np.arctan2(accel[kept, 1] - o.accel_bias_y, accel[kept, 2] - o.accel_bias_z)
        alpha = blend(steps, dt, gyro[kept], accel[kept], o)
        increment = dt * (gyro[kept, 0] - o.gyro_bias)
        seed = steps != Step.OK
        # first guess of the branches: whole turns between consecutive θa, none on a seed
        turns = np.zeros(len(theta_a))
        turns[1:] = np.cumsum(np.round((theta_a[:-1] - theta_a[1:]) / TWO_PI))
        turns = np.where(seed, 0.0, turns - np.maximum.accumulate(np.where(seed, turns, -np.inf)))
        angle = np.empty(len(theta_a))
        start, count = 0, len(theta_a)
        while start < count:
            stop = min(start + _BLOCK, count)
            drive = (1.0 - alpha[start:stop]) * (theta_a[start:stop] + TWO_PI * turns[start:stop])
            drive += alpha[start:stop] * increment[start:stop]
            if start > 0:
                drive[0] += alpha[start] * angle[start - 1]
            angle[start:stop] = linear_recursion(alpha[start:stop, None, None],
                                                 drive[:, None])[:, 0]
            previous = angle[start - 1:stop - 1] if start > 0 else np.r_[0.0, angle[:stop - 1]]
            needed = _turns(theta_a[start:stop], previous + increment[start:stop])
            wrong = np.flatnonzero(~seed[start:stop] & (needed != turns[start:stop]))
            if not len(wrong):
                start = stop
                continue
            # the rest of the turns were counted from the wrong branch: shift them up to the
            # next seed, and solve again from the first wrong sample
            start += wrong[0]
            later_seeds = np.flatnonzero(seed[start:])
            end = start + later_seeds[0] if len(later_seeds) else count
            turns[start:end] += needed[wrong[0]] - turns[start]
        out[kept] = wrap_angle(angle)
        return out


def _turns(theta_a, predicted):
    """Return the whole turns that put θa within [−pi, pi) of the prediction (rad)."""
    return -np.floor((theta_a - predicted + math.pi) / TWO_PI)
