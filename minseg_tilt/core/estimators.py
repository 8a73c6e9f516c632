"""
The lab's three tilt estimators: gyro integration, accelerometer tilt, complementary filter.

All angles are radians about the MinSeg body x axis (the lab's Figure 3.2): 0 lying flat
with the battery holder down, -pi/2 standing on its wheels. Rates are rad/s,
accelerations m/s², times s.

Each estimator has a per-sample ``update`` (what a ROS node calls) and a ``batch``
classmethod over arrays that gives the same numbers as a fresh instance's ``update`` loop.
A sample an estimator cannot use (non-finite input, zero acceleration, a stamp refused by
:mod:`minseg_tilt.core.timing`) leaves its state unchanged, is counted in ``skipped`` and
gives ``None`` (``NaN`` in a batch).
"""

from collections.abc import Sequence
import dataclasses
import math

from minseg_tilt.core.recursion import linear_recursion
from minseg_tilt.core.scaling import SATURATION_FRACTION, STANDARD_GRAVITY
from minseg_tilt.core.timing import classify_steps, finite_samples, is_finite, SampleTimer, Step
import numpy as np
from scipy import signal

TWO_PI = 2.0 * math.pi

# Valid range of each parameter (inclusive), shared by the core and the ROS descriptors.
PARAMETER_RANGES = {
    'gyro_bias': (-35.0, 35.0),        # rad/s, beyond the ±2000 °/s full scale
    'accel_bias_y': (-160.0, 160.0),   # m/s², ±16 g
    'accel_bias_z': (-160.0, 160.0),   # m/s²
    'alpha': (0.0, 1.0),
    'sample_time': (0.0, 10.0),        # s
    'max_gap': (0.001, 3600.0),        # s
    'time_constant': (0.0, 1000.0),    # s
    'gating_acceleration': (1e-6, 100.0),  # m/s²
    'gyro_full_scale': (0.0, 100.0),   # rad/s
    'gravity': (1.0, 30.0),            # m/s²
}
_BLOCK = 1 << 16  # samples the complementary batch solves before checking their θa branches


@dataclasses.dataclass(frozen=True)
class EstimatorParams:
    """Tuning shared by the lab's estimators; assign a new one to retune live."""

    gyro_bias: float = 0.0      # rad/s, subtracted from the x rate (lab Preparation 8)
    accel_bias_y: float = 0.0   # m/s², subtracted from a_y (lab Task 11)
    accel_bias_z: float = 0.0   # m/s², subtracted from a_z (lab Task 11)
    alpha: float = 0.98         # complementary filter constant of eq. 3.2
    sample_time: float = 0.0    # s; the lab's Ts, or 0 to take dt from the stamps
    max_gap: float = 0.5        # s; a longer stamp gap is not integrated
    # Complementary filter options beyond the lab (all off: eq. 3.2 exactly)
    time_constant: float = 0.0  # s, τ; > 0 gives α = τ/(τ + dt) per sample instead of alpha
    accel_gating: bool = False  # weight the accelerometer down while | |a| − g | is large
    gating_acceleration: float = 1.0  # m/s², the | |a| − g | that halves that weight
    saturation: bool = False    # on a clipped gyro sample, take θa instead of integrating
    gyro_full_scale: float = math.radians(250.0)  # rad/s, the clipping level; 0 = never
    gravity: float = STANDARD_GRAVITY  # m/s²

    def __post_init__(self) -> None:
        for name, (low, high) in PARAMETER_RANGES.items():
            value = getattr(self, name)
            if not (low <= value <= high):
                raise ValueError(f'{name} must be in [{low}, {high}], got {value}')


@dataclasses.dataclass
class SkipCounts:
    """Samples an estimator could not use, by reason."""

    nonfinite: int = 0       # NaN or inf in a used input
    zero_accel: int = 0      # acceleration (0, 0) in the y-z plane: no direction
    nonpositive_dt: int = 0  # duplicate or backwards stamp
    gap: int = 0             # stamp more than max_gap after the last one

    @property
    def total(self) -> int:
        """Return the number of samples skipped for any reason."""
        return self.nonfinite + self.zero_accel + self.nonpositive_dt + self.gap


def accel_angle(a_y: float, a_z: float, bias_y: float = 0.0, bias_z: float = 0.0) -> float:
    """Return the tilt (rad) from the bias-compensated accelerations (m/s²), θa = atan2."""
    return math.atan2(a_y - bias_y, a_z - bias_z)


def wrap_angle(angle: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle or array of angles (rad) to [-pi, pi)."""
    return (angle + math.pi) % TWO_PI - math.pi


class _TiltEstimator:
    """Bookkeeping common to the estimators: parameters, timer, skip counters."""

    def __init__(self, params: EstimatorParams | None = None) -> None:
        self.params = params if params is not None else EstimatorParams()
        self.skipped = SkipCounts()
        self._timer = SampleTimer()
        self.reset()

    def reset(self) -> None:
        """Restart the estimate; the next sample is treated as the first."""
        self._timer.reset()

    def _step(self, t: float) -> tuple[Step, float] | None:
        step, dt = self._timer.step(t, self.params.sample_time, self.params.max_gap)
        if step == Step.NONPOSITIVE:
            self.skipped.nonpositive_dt += 1
            return None
        if step == Step.GAP:
            self.skipped.gap += 1
            return None
        return step, dt

    def _usable_accel(self, t: float, accel: Sequence[float]) -> bool:
        if not is_finite(t, accel[1], accel[2]):
            self.skipped.nonfinite += 1
            return False
        p = self.params
        if (accel[1] == 0.0 and accel[2] == 0.0) or (
                accel[1] == p.accel_bias_y and accel[2] == p.accel_bias_z):
            self.skipped.zero_accel += 1
            return False
        return True


def _usable_accel_mask(t: np.ndarray, accel: np.ndarray, p: EstimatorParams) -> np.ndarray:
    a_y, a_z = accel[:, 1], accel[:, 2]
    finite = np.isfinite(t) & np.isfinite(a_y) & np.isfinite(a_z)
    zero = ((a_y == 0.0) & (a_z == 0.0)) | ((a_y == p.accel_bias_y) & (a_z == p.accel_bias_z))
    return finite & ~zero


class GyroIntegrator(_TiltEstimator):
    """
    Integrate the bias-compensated x rate, Euler backward (lab eq. 2.2).

    θ(k) = θ(k−1) + Ts·(ω(k) − b), θ(0) = 0: a relative angle that drifts with any
    residual bias. The first sample's rate is never used. The angle is not wrapped.
    """

    def reset(self) -> None:
        """Restart the integral at 0 rad."""
        super().reset()
        self.angle = 0.0

    def update(self, t: float, gyro: Sequence[float], accel: Sequence[float]) -> float | None:
        """Integrate one sample: t (s), gyro (rad/s, x y z); return θ (rad) or None."""
        if not is_finite(t, gyro[0]):
            self.skipped.nonfinite += 1
            return None
        step = self._step(t)
        if step is None:
            return None
        kind, dt = step
        if kind == Step.OK:
            self.angle += dt * (gyro[0] - self.params.gyro_bias)  # eq. 2.2
        return self.angle

    @classmethod
    def batch(cls, t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
              params: EstimatorParams | None = None) -> np.ndarray:
        """Return θ (rad) for every sample, NaN where skipped; see :meth:`update`."""
        p = params if params is not None else EstimatorParams()
        t = np.asarray(t, dtype=float)
        omega = np.asarray(gyro, dtype=float)[:, 0]
        out = np.full(len(t), np.nan)
        used = np.flatnonzero(np.isfinite(t) & np.isfinite(omega))
        steps, dt = classify_steps(t[used], p.sample_time, p.max_gap)
        kept = steps <= Step.RESTART
        increments = np.where(steps == Step.OK, dt * (omega[used] - p.gyro_bias), 0.0)
        out[used[kept]] = np.cumsum(increments[kept])  # eq. 2.2 summed
        return out


class AccelTilt(_TiltEstimator):
    """
    Tilt from the direction of the specific force, θa = atan2(a_y − b_y, a_z − b_z).

    No drift, but noisy and wrong while the robot accelerates (lab Tasks 6, 8, 11).
    """

    def update(self, t: float, gyro: Sequence[float], accel: Sequence[float]) -> float | None:
        """Return θa (rad) for one sample (accel m/s², x y z), or None if unusable."""
        if not self._usable_accel(t, accel) or self._step(t) is None:
            return None
        p = self.params
        return accel_angle(accel[1], accel[2], p.accel_bias_y, p.accel_bias_z)

    @classmethod
    def batch(cls, t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
              params: EstimatorParams | None = None) -> np.ndarray:
        """Return θa (rad) for every sample, NaN where skipped; see :meth:`update`."""
        p = params if params is not None else EstimatorParams()
        t = np.asarray(t, dtype=float)
        accel = np.asarray(accel, dtype=float)
        out = np.full(len(t), np.nan)
        used = np.flatnonzero(_usable_accel_mask(t, accel, p))
        steps, _ = classify_steps(t[used], p.sample_time, p.max_gap)
        kept = used[steps <= Step.RESTART]
        out[kept] = np.arctan2(accel[kept, 1] - p.accel_bias_y, accel[kept, 2] - p.accel_bias_z)
        return out


class ComplementaryFilter(_TiltEstimator):
    """
    Fuse gyro and accelerometer tilt, lab eq. 3.2.

    θc(k) = (1−α)·θa(k) + α·(θc(k−1) + Ts·(ω(k) − b)), seeded with θa on the first sample
    (and again after a stamp gap). θa is taken on its branch within ±pi of the prediction
    θc(k−1) + Ts·(ω(k) − b), so a robot passing upside down follows through, and a tap
    that flips θa across ±pi costs no turn; the published angle is wrapped to [-pi, pi)
    like θa. Any non-finite input skips the sample.

    Options beyond the lab, each with its own switch in :class:`EstimatorParams` (all off by
    default): ``time_constant`` τ > 0 makes α = τ/(τ + dt) follow the actual sample
    spacing; ``accel_gating`` divides the accelerometer weight 1 − α by
    1 + (| |a| − g |/``gating_acceleration``)² while the robot accelerates (Task 8);
    ``saturation`` takes θa instead of integrating a clipped gyro rate (Task 7).
    """

    def reset(self) -> None:
        """Restart the filter: the next sample seeds it with its θa."""
        super().reset()
        self._angle = 0.0  # θc (rad) on the branch of the previous samples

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
        p = self.params
        theta_a = accel_angle(accel[1], accel[2], p.accel_bias_y, p.accel_bias_z)
        if kind != Step.OK:
            self._angle = theta_a
            return wrap_angle(theta_a)
        increment = dt * (gyro[0] - p.gyro_bias)
        theta_a += TWO_PI * _turns(theta_a, self._angle + increment)
        alpha = _alpha(p, dt, gyro, accel)
        # eq. 3.2, grouped as α·θc(k−1) + [(1−α)·θa(k) + α·Ts·(ω(k) − b)]
        self._angle = alpha * self._angle + ((1.0 - alpha) * theta_a + alpha * increment)
        return wrap_angle(self._angle)

    @classmethod
    def batch(cls, t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
              params: EstimatorParams | None = None) -> np.ndarray:
        """
        Return θc (rad) for every sample, NaN where skipped; see :meth:`update`.

        Eq. 3.2 is the recursion y(k) = α(k)·y(k−1) + u(k), whose inputs depend on the data
        only once the branch of each θa is known: blocks are solved with
        ``scipy.signal.lfilter`` (constant α) or a banded solve (α per sample), the branches
        checked against the solution, and a block re-solved from its first wrong branch.
        """
        p = params if params is not None else EstimatorParams()
        t = np.asarray(t, dtype=float)
        gyro = np.asarray(gyro, dtype=float)
        accel = np.asarray(accel, dtype=float)
        out = np.full(len(t), np.nan)
        used = np.flatnonzero(finite_samples(t, gyro, accel) & _usable_accel_mask(t, accel, p))
        steps, dt = classify_steps(t[used], p.sample_time, p.max_gap)
        kept_mask = steps <= Step.RESTART
        kept = used[kept_mask]
        steps, dt = steps[kept_mask], dt[kept_mask]
        theta_a = np.arctan2(accel[kept, 1] - p.accel_bias_y, accel[kept, 2] - p.accel_bias_z)
        seed = steps != Step.OK
        alpha = np.where(seed, 0.0, _alpha_batch(p, dt, gyro[kept], accel[kept]))
        increment = dt * (gyro[kept, 0] - p.gyro_bias)
        turns = _first_guess_of_turns(theta_a, seed)
        constant = p.time_constant == 0.0 and not p.accel_gating and not p.saturation
        angle = np.empty(len(theta_a))
        start = 0
        while start < len(theta_a):
            stop = min(start + _BLOCK, len(theta_a))
            block = slice(start, stop)
            drive = (1.0 - alpha[block]) * (theta_a[block] + TWO_PI * turns[block])
            drive += alpha[block] * increment[block]
            previous = angle[start - 1] if start > 0 else 0.0
            angle[block] = _solve(alpha[block], drive, previous, seed[block], constant)
            before = np.concatenate(([previous], angle[start:stop - 1]))
            needed = _turns(theta_a[block], before + increment[block])
            wrong = np.flatnonzero(~seed[block] & (needed != turns[block]))
            if not len(wrong):
                start = stop
                continue
            # from the first wrong branch to the next seed every turn is off by the same
            start += wrong[0]
            later_seeds = np.flatnonzero(seed[start:])
            end = start + later_seeds[0] if len(later_seeds) else len(theta_a)
            turns[start:end] += needed[wrong[0]] - turns[start]
        out[kept] = wrap_angle(angle)
        return out


def _turns(theta_a, predicted):
    """Return the whole turns that put θa (rad) within [−pi, pi) of the prediction (rad)."""
    return -np.floor((theta_a - predicted + math.pi) / TWO_PI)


def _first_guess_of_turns(theta_a: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """Return the turns counted between consecutive θa, from 0 at every seed."""
    turns = np.zeros(len(theta_a))
    turns[1:] = np.cumsum(np.round((theta_a[:-1] - theta_a[1:]) / TWO_PI))
    last_seed = np.maximum.accumulate(np.where(seed, np.arange(len(seed)), 0))
    return turns - turns[last_seed]


def _solve(alpha: np.ndarray, drive: np.ndarray, previous: float, seed: np.ndarray,
           constant: bool) -> np.ndarray:
    """
    Return y(k) = α(k)·y(k−1) + drive(k) over a block that follows y = ``previous``.

    With ``constant`` α is the same on every sample but the seeds (α = 0 there), and each
    run between seeds is one ``lfilter``; otherwise the block is one banded solve.
    """
    if not constant:
        drive = drive.copy()
        drive[0] += alpha[0] * previous
        return linear_recursion(alpha[:, None, None], drive[:, None])[:, 0]
    y = np.empty(len(drive))
    starts = [0, *np.flatnonzero(seed[1:]) + 1]
    for start, stop in zip(starts, [*starts[1:], len(drive)]):
        if seed[start]:
            y[start] = drive[start]
            first, before = start + 1, y[start]
        else:
            first, before = start, previous
        if stop > first:
            a = alpha[first]
            y[first:stop], _ = signal.lfilter([1.0], [1.0, -a], drive[first:stop],
                                              zi=[a * before])
    return y


def _alpha(p: EstimatorParams, dt: float, gyro: Sequence[float],
           accel: Sequence[float]) -> float:
    """Return the filter constant α of one sample under the options of ``p``."""
    alpha = p.time_constant / (p.time_constant + dt) if p.time_constant > 0.0 else p.alpha
    if p.accel_gating:
        norm = math.sqrt(accel[0] ** 2 + (accel[1] - p.accel_bias_y) ** 2
                         + (accel[2] - p.accel_bias_z) ** 2)
        excess = (norm - p.gravity) / p.gating_acceleration
        alpha = 1.0 - (1.0 - alpha) / (1.0 + excess * excess)
    if p.saturation and p.gyro_full_scale > 0.0 and (
            max(abs(w) for w in gyro) >= p.gyro_full_scale * SATURATION_FRACTION):
        alpha = 0.0
    return alpha


def _alpha_batch(p: EstimatorParams, dt: np.ndarray, gyro: np.ndarray,
                 accel: np.ndarray) -> np.ndarray:
    """Return α for every sample, as :func:`_alpha`."""
    if p.time_constant > 0.0:
        alpha = p.time_constant / (p.time_constant + dt)
    else:
        alpha = np.full(len(dt), p.alpha)
    if p.accel_gating:
        a = accel - np.array([0.0, p.accel_bias_y, p.accel_bias_z])
        excess = (np.sqrt(a[:, 0] ** 2 + a[:, 1] ** 2 + a[:, 2] ** 2) - p.gravity)
        excess /= p.gating_acceleration
        alpha = 1.0 - (1.0 - alpha) / (1.0 + excess * excess)
    if p.saturation and p.gyro_full_scale > 0.0:
        clipped = np.abs(gyro).max(axis=1) >= p.gyro_full_scale * SATURATION_FRACTION
        alpha = np.where(clipped, 0.0, alpha)
    return alpha


def accel_lowpass(alpha: float, sample_time: float) -> signal.TransferFunction:
    """Return Ha(z) = (1−α)·z / (z − α), the filter on θa in eq. 3.4 (dt in s)."""
    return signal.TransferFunction([1.0 - alpha, 0.0], [1.0, -alpha], dt=sample_time)


def gyro_highpass(alpha: float, sample_time: float) -> signal.TransferFunction:
    """Return Hg(z) = α·(z − 1) / (z − α), the filter on θg in eq. 3.4 (dt in s)."""
    return signal.TransferFunction([alpha, -alpha], [1.0, -alpha], dt=sample_time)


def time_constant(alpha: float, sample_time: float) -> float:
    """Return the complementary filter's time constant τ = α·Ts/(1−α) in s."""
    return math.inf if alpha >= 1.0 else alpha * sample_time / (1.0 - alpha)
