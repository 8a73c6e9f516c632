"""
Tilt Kalman filter: the up direction and the gyro bias as states, tuned by sensor physics.

The filter tracks u, the earth's up direction in the sensor frame (what the accelerometer
reads at rest, normalised), and b, the gyro bias (rad/s, three axes). The tilt about x is
θ = atan2(u_y, u_z): the lab's atan2(a_y, a_z) convention, 0 flat, -pi/2 standing.

Model, per sample of spacing dt (s):

* propagation with all three gyro axes (gravity-vector propagation, exact for any rotation):
  u⁻ = A_r·u + dt·((b − b_r) × ū), with A_r = exp(−[(ω − b_r)·dt]×) the rotation of the
  rate ω (rad/s) less the rest bias b_r (below, data only);
* measurement: the specific force in g, a/g (not normalised: the average of a/g over a
  zero-mean vibration or push is the up direction, that of a/|a| is not), low-passed in an
  almost inertial frame before it is used: f = (1 − k)·A_r·f + k·a/g, k = 1 − exp(−dt/T_f),
  a first-order low pass of time constant T_f (s) whose state turns with the gyro rate less
  the rest bias (A_r), so the low pass delays only the specific
  force's change relative to the gyro-propagated frame (pushes, taps, vibration), not the
  body's rotation; â = f = u + noise;
* correction: u = u⁻ + g₁·e and b = b + g₂·(ū × e), e = â − u⁻;
* at rest: b = (1 − g_r)·b + g_r·l_ω (below).

With the correction's own first-order low pass the accelerometer path is second order (the
idea of VQF's inertial-frame accelerometer filter, Laidig & Seel 2023), which rejects
hand-held motion, taps and vibration far better than one first-order correction.

Rest detection (VQF's idea and default thresholds; the code is this module's own): l, a
first-order low pass (time constant T_l) of the gyro rate and the specific force; the sensor
is still where |ω − l_ω| < ω_r, |a − l_a| < a_r and every |l_ω| < ω_r (a slow turn is no
bias), and at rest once it has been still for T_r s. At rest the gyro reads the bias on all
three axes, also the one along gravity that the accelerometer cannot see: the rest bias b_r
(starting at (gyro_bias, 0, 0)) and b are pulled to l_ω with the running-mean gain
g_r = max(1/n, 1 − exp(−dt·K_b/N_g)) over the n rest samples seen so far. b_r depends on the
data only; the pre-filter turns with it rather than with the learned b because the learned b
would put the pre-filter's lag inside the bias loop, which the benchmark shows then rings
(and compensating the lag with b instead makes it diverge). The price: a bias that neither
the configuration nor a rest removes makes f lag the up direction by about T_f·(b × u), a
tilt error of about T_f·b_x (rad) on a sensor that never rests.

ū is a reference up direction from a stage without the learned bias (the propagation A_r
with a scalar Kalman gain, on â): it linearises the bias term, so both stages are linear
recursions with coefficients that depend on the data only. That makes the batch a few exact
banded triangular solves (LAPACK dtbtrs) instead of a Python loop, and lets the per-sample
filter give the same numbers. The bias component along ū does not change the tilt and is
never corrected.

Gains are the steady-state Kalman gains of the per-axis angle-and-bias model, evaluated per
sample from the physical noise figures (continuous-time power spectral densities):

* gyro angle random walk q_g = N_g² (rad²/s) from the gyro noise density N_g (rad/s/√Hz);
* bias random walk q_b = K_b² (rad²/s³) from the bias random walk K_b (rad/s/√s);
* accelerometer direction noise r = (N_a² + T_d·s)/g² (rad²·s) from the accelerometer noise
  density N_a (m/s²/√Hz), where s (m²/s⁴) is the power of d = | |a| − g |, the part of the
  specific force that gravity cannot explain (Task 8: the robot accelerates), averaged over
  T_w s, less the accelerometer's own noise, and treated as a disturbance with correlation
  time T_d (s); T_d = 0 (the default: the benchmark shows the gating costs accuracy on
  every disturbed recording) keeps the accelerometer weight constant;

k₁ = √(q_g/r + 2√(q_b/r)), k₂ = √(q_b/r) (1/s and 1/s²), g₁ = 1 − exp(−k₁·dt), g₂ = k₂·dt.
After a seed, until these take over, the growing-memory gains of an unknown constant angle
and bias are used (what a Kalman filter with an unbounded initial covariance does).
A sample with a gyro axis at its full scale (Task 7) carries an unknown rate: its angle
noise grows by the full scale squared over the step and the bias is not corrected on it.
"""

from collections.abc import Sequence
import dataclasses
import math

from minseg_tilt.core.estimators import _TiltEstimator
from minseg_tilt.core.recursion import CHUNK, linear_recursion
from minseg_tilt.core.scaling import SATURATION_FRACTION, STANDARD_GRAVITY
from minseg_tilt.core.timing import classify_steps, is_finite, Step
import numpy as np
from scipy.linalg import lapack

# MPU-6050 datasheet (PS-MPU-6000A rev 3.4): rate noise spectral density 0.005 °/s/√Hz,
# accelerometer power spectral density 400 µg/√Hz.
MPU6050_GYRO_NOISE_DENSITY = math.radians(0.005)              # rad/s/√Hz
MPU6050_ACCEL_NOISE_DENSITY = 400e-6 * STANDARD_GRAVITY      # m/s²/√Hz
MPU6050_GYRO_FULL_SCALE = math.radians(250.0)                # rad/s, the lab's ±250 °/s

# Valid range of each parameter (inclusive), shared by the core and the ROS descriptors.
KALMAN_RANGES = {
    'gyro_noise_density': (0.0, 1.0),          # rad/s/√Hz
    'gyro_bias_walk': (0.0, 1.0),              # rad/s/√s
    'accel_noise_density': (1e-9, 10.0),       # m/s²/√Hz
    'accel_lowpass_time': (0.0, 100.0),        # s; 0 = no pre-filter
    'rest_gyro_threshold': (0.0, 10.0),        # rad/s; 0 = no rest detection
    'rest_accel_threshold': (0.0, 100.0),      # m/s²
    'rest_time': (0.0, 3600.0),                # s
    'rest_filter_time': (1e-3, 100.0),         # s
    'accel_disturbance_time': (0.0, 100.0),    # s
    'disturbance_window': (0.0, 100.0),        # s
    'gyro_full_scale': (0.0, 100.0),           # rad/s; 0 = no saturation check
    'gravity': (1.0, 100.0),                   # m/s²
    'gyro_bias': (-35.0, 35.0),                # rad/s, initial x bias
    'accel_bias_y': (-160.0, 160.0),           # m/s²
    'accel_bias_z': (-160.0, 160.0),           # m/s²
    'sample_time': (0.0, 10.0),                # s
    'max_gap': (0.001, 3600.0),                # s
}


@dataclasses.dataclass(frozen=True)
class KalmanParams:
    """Tuning of the tilt Kalman filter, in physical units; assign a new one to retune live."""

    gyro_noise_density: float = MPU6050_GYRO_NOISE_DENSITY     # rad/s/√Hz, N_g
    gyro_bias_walk: float = 1e-5                               # rad/s/√s, K_b
    accel_noise_density: float = MPU6050_ACCEL_NOISE_DENSITY   # m/s²/√Hz, N_a
    accel_lowpass_time: float = 1.2                            # s, T_f; 0 = no pre-filter
    rest_gyro_threshold: float = math.radians(2.0)             # rad/s, ω_r; 0 = never at rest
    rest_accel_threshold: float = 0.5                          # m/s², a_r
    rest_time: float = 1.5                                     # s, T_r
    rest_filter_time: float = 0.5                              # s, T_l
    accel_disturbance_time: float = 0.0                        # s, T_d; 0 = no gating
    disturbance_window: float = 1.0                            # s, T_w
    gyro_full_scale: float = MPU6050_GYRO_FULL_SCALE           # rad/s; 0 = never saturated
    gravity: float = STANDARD_GRAVITY                          # m/s², g
    gyro_bias: float = 0.0        # rad/s, the x bias the filter starts from (lab Prep. 8)
    accel_bias_y: float = 0.0     # m/s², subtracted from a_y (lab Task 11)
    accel_bias_z: float = 0.0     # m/s², subtracted from a_z
    sample_time: float = 0.0      # s; the lab's Ts, or 0 to take dt from the stamps
    max_gap: float = 0.5          # s; a longer stamp gap is not integrated

    def __post_init__(self) -> None:
        for name, (low, high) in KALMAN_RANGES.items():
            value = getattr(self, name)
            if not (low <= value <= high):
                raise ValueError(f'{name} must be in [{low}, {high}], got {value}')


@dataclasses.dataclass(frozen=True)
class Gains:
    """Per-sample coefficients derived from KalmanParams (arrays or floats)."""

    reference: np.ndarray   # scalar Kalman gain of the bias-free reference stage
    angle: np.ndarray       # g₁ = 1 − exp(−k₁·dt)
    bias: np.ndarray        # g₂ = k₂·dt (1/s), 0 on a saturated sample


def gains(dt, power, saturated, count, p: KalmanParams) -> Gains:
    """
    Return the gains for steps dt (s), disturbance power s (m²/s⁴), saturation, sample count.

    ``count`` is the number of samples since the filter was seeded (1 on the seed). Until
    the steady-state gains take over, the growing-memory gains of a constant angle and bias
    (the Kalman gains of an unknown start, 2(2n − 1)/(n(n + 1)) and 6/(n(n + 1)·dt)) are
    used, weighted down by the same disturbance factor as the accelerometer noise.
    """
    dt = np.where(dt > 0.0, dt, 1.0)  # a seeding sample (dt = 0) uses no gain
    noise = p.accel_noise_density ** 2
    # the accelerometer's own noise in (|a| − g)² (per-sample variance N_a²/dt) is no motion
    disturbance = p.accel_disturbance_time * np.maximum(power - noise / dt, 0.0)
    r = (noise + disturbance) / p.gravity ** 2                              # rad²·s
    weight = noise / (noise + disturbance)
    q_g = p.gyro_noise_density ** 2 + saturated * (p.gyro_full_scale ** 2 * dt)  # rad²/s
    q_b = p.gyro_bias_walk ** 2                                            # rad²/s³
    # reference stage: exact discrete steady state of θ(k) = θ(k−1) + w, z = θ + v
    q = q_g * dt
    r_k = r / dt
    prior = 0.5 * (q + np.sqrt(q * q + 4.0 * q * r_k))
    k2 = np.sqrt(q_b / r)
    k1 = np.sqrt(q_g / r + 2.0 * k2)
    n = np.maximum(count, 1.0)
    angle = np.maximum(-np.expm1(-k1 * dt), weight * 2.0 * (2.0 * n - 1.0) / (n * (n + 1.0)))
    bias = np.maximum(k2 * dt, weight * 6.0 / (n * (n + 1.0) * dt))
    reference = np.maximum(prior / (prior + r_k), weight / n)
    return Gains(reference=reference, angle=np.minimum(angle, 1.0),
                 bias=np.where(saturated, 0.0, bias))


def counts(steps: np.ndarray) -> np.ndarray:
    """Return the number of samples since the last seed (FIRST or RESTART), 1 on a seed."""
    index = np.arange(len(steps))
    last_seed = np.maximum.accumulate(np.where(steps != Step.OK, index, 0))
    return (index - last_seed + 1).astype(float)


def rotations(phi: np.ndarray) -> np.ndarray:
    """
    Return exp([φ]×) (N, 3, 3) for rotation vectors φ (N, 3) in rad (Rodrigues).

    exp([φ]×) = I + s·[φ]× + c·[φ]×², [φ]×² = φφᵀ − |φ|²·I, s = sin|φ|/|φ|,
    c = (1 − cos|φ|)/|φ|² (their series below 1e-4 rad).
    """
    theta2 = np.einsum('ij,ij->i', phi, phi)
    small = theta2 < 1e-8
    safe = np.where(small, 1.0, np.sqrt(theta2))
    s = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    c = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    # the entry [k, i, j] is stored at [i, j, k]: every entry's series is contiguous
    components = np.ascontiguousarray(phi.T)
    out = np.multiply(c, components[:, None] * components[None, :])
    diagonal = 1.0 - c * theta2
    sx, sy, sz = s * components
    out[0, 0] += diagonal
    out[1, 1] += diagonal
    out[2, 2] += diagonal
    out[0, 1] -= sz
    out[1, 0] += sz
    out[0, 2] += sy
    out[2, 0] -= sy
    out[1, 2] -= sx
    out[2, 1] += sx
    return out.transpose(2, 0, 1)


def _measurements(accel: np.ndarray, p: KalmanParams) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the bias-compensated specific force in g (N, 3) and | |a| − g |² (N,) in m²/s⁴.

    The specific force is not normalised: its average over a vibration is the up direction,
    the average of a/|a| is not (the norm varies with the vibration's phase).
    """
    a = accel - np.array([0.0, p.accel_bias_y, p.accel_bias_z])
    excess = np.sqrt(np.einsum('ij,ij->i', a, a)) - p.gravity
    return a / p.gravity, excess * excess


def _power_coefficients(steps: np.ndarray, dt: np.ndarray, excess2: np.ndarray,
                        p: KalmanParams) -> tuple[np.ndarray, np.ndarray]:
    """Return (m, c) of the disturbance power s(k) = β·s(k−1) + (1 − β)·d(k)², β = e^(−dt/T_w)."""
    window = max(p.disturbance_window, 1e-9)
    beta = np.where(steps == Step.OK, np.exp(-dt / window), 0.0)
    return beta[:, None, None], ((1.0 - beta) * excess2)[:, None]


def _saturated(gyro: np.ndarray, p: KalmanParams) -> np.ndarray:
    """Return True where a gyro axis reads at its full scale (clipped)."""
    if p.gyro_full_scale <= 0.0:
        return np.zeros(len(gyro), dtype=bool)
    return np.any(np.abs(gyro) >= p.gyro_full_scale * SATURATION_FRACTION, axis=1)


def _inputs(steps: np.ndarray, dt: np.ndarray, gyro: np.ndarray, rest_bias: np.ndarray,
            power: np.ndarray, count: np.ndarray, p: KalmanParams) -> tuple[Gains, np.ndarray]:
    """Return the gains and the rotations A_r = exp(−[(ω − b_r)·dt]×) (zero on seeds)."""
    g = gains(dt, power, _saturated(gyro, p), count, p)
    rotation = rotations(-(gyro - rest_bias) * dt[:, None])
    rotation[steps != Step.OK] = 0.0
    return g, rotation


def _lowpass_coefficients(steps: np.ndarray, dt: np.ndarray, gyro: np.ndarray,
                          rotation: np.ndarray, specific_force: np.ndarray,
                          p: KalmanParams) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (m, c) of the pre-filter f(k) = (1 − k)·A₀·f(k−1) + k·a/g, k = 1 − e^(−dt/T_f).

    A_r = exp(−[(ω − b_r)·dt]×) turns with the gyro rate less the rest bias b_r (rad/s).
    A clipped rate (Task 7) says nothing about the rotation: the pre-filter restarts from a/g
    there (k = 1).
    """
    if p.accel_lowpass_time <= 0.0:
        return np.zeros((len(dt), 3, 3)), specific_force
    ok = (steps == Step.OK) & ~_saturated(gyro, p)
    k = np.where(ok, -np.expm1(-dt / p.accel_lowpass_time), 1.0)
    return (1.0 - k)[:, None, None] * rotation, k[:, None] * specific_force


def _rest_lowpass_coefficients(steps: np.ndarray, dt: np.ndarray, gyro: np.ndarray,
                               accel: np.ndarray,
                               p: KalmanParams) -> tuple[np.ndarray, np.ndarray]:
    """Return (β, c) of the rest detector's low pass l(k) = β·l(k−1) + (1 − β)·(ω, a)."""
    beta = np.where(steps == Step.OK, np.exp(-dt / p.rest_filter_time), 0.0)
    return beta, (1.0 - beta)[:, None] * np.hstack([gyro, accel])


def _still(steps: np.ndarray, gyro: np.ndarray, accel: np.ndarray, lowpass: np.ndarray,
           p: KalmanParams) -> np.ndarray:
    """
    Return True where the sensor looks still: ω and a within ω_r and a_r of their low pass l.

    The low-passed rate itself must be below ω_r too (a slow turn is not a bias).
    """
    deviation_g = gyro - lowpass[:, :3]
    deviation_a = accel - lowpass[:, 3:]
    return ((steps == Step.OK)
            & (np.einsum('ij,ij->i', deviation_g, deviation_g) < p.rest_gyro_threshold ** 2)
            & (np.einsum('ij,ij->i', deviation_a, deviation_a) < p.rest_accel_threshold ** 2)
            & np.all(np.abs(lowpass[:, :3]) < p.rest_gyro_threshold, axis=1))


def _rest_bias_gain(rest: np.ndarray, rest_count: np.ndarray, dt: np.ndarray,
                    p: KalmanParams) -> np.ndarray:
    """
    Return the rest bias gain g_r: the running mean 1/n of the n rest samples seen so far.

    At rest the gyro reads the bias plus noise of density N_g; the gain never falls below
    1 − exp(−dt·K_b/N_g), the steady Kalman gain of a bias that walks with K_b.
    """
    if p.gyro_noise_density > 0.0:
        floor = -np.expm1(-dt * p.gyro_bias_walk / p.gyro_noise_density)
    else:
        floor = np.ones(len(dt))
    return np.where(rest, np.maximum(floor, 1.0 / np.maximum(rest_count, 1.0)), 0.0)


def _rest_coupling(m: np.ndarray, c: np.ndarray, gain: np.ndarray,
                   rate: np.ndarray) -> None:
    """Pull the bias rows of (m, c) to the low-passed rate at rest: b = (1 − g_r)·b + g_r·l_ω."""
    at_rest = np.flatnonzero(gain)
    keep = (1.0 - gain[at_rest])[:, None]
    m[at_rest, 3:, :] *= keep[:, :, None]
    c[at_rest, 3:] = keep * c[at_rest, 3:] + gain[at_rest, None] * rate[at_rest]


def _reference_coefficients(steps: np.ndarray, g: Gains, rotation: np.ndarray,
                            direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (m, c) of the bias-free stage v(k) = (1 − k)·A·v(k−1) + k·â."""
    k = np.where(steps == Step.OK, g.reference, 1.0)
    return (1.0 - k)[:, None, None] * rotation, k[:, None] * direction


def _main_coefficients(ok: np.ndarray, dt: np.ndarray, angle_gain: np.ndarray,
                       bias_gain: np.ndarray, rotation: np.ndarray, direction: np.ndarray,
                       reference: np.ndarray,
                       rest_bias: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (m, c) of the state (u, b) given the reference up direction ū.

    ``ok`` is True on an integrated step (not a seed), dt the step (s), angle_gain g₁ and
    bias_gain g₂ (1/s) the gains, rotation A_r, direction â (g), rest_bias b_r (rad/s).
    A_r turns with ω − b_r, so the propagation is u⁻ = A_r·u + dt·((b − b_r) × ū).
    """
    g1 = np.where(ok, angle_gain, 1.0)
    g2 = np.where(ok, bias_gain, 0.0)
    keep = 1.0 - g1
    # components first (index [i, k] or [i, j, k]): every entry's series is contiguous
    a = rotation.transpose(1, 2, 0)
    reference = np.ascontiguousarray(reference.T)
    ref = reference / np.sqrt(reference[0] ** 2 + reference[1] ** 2 + reference[2] ** 2)
    rx, ry, rz = ref
    m = np.empty((6, 6, len(dt)))
    np.multiply(keep, a, out=m[:3, :3])
    # −(1 − g₁)·dt·[ū]×
    s = keep * dt
    sx, sy, sz = s * rx, s * ry, s * rz
    m[0, 3], m[0, 4], m[0, 5] = 0.0, sz, -sy
    m[1, 3], m[1, 4], m[1, 5] = -sz, 0.0, sx
    m[2, 3], m[2, 4], m[2, 5] = sy, -sx, 0.0
    # −g₂·[ū]×·A, row by row: [ū]× A = (ū_y·A₂ − ū_z·A₁, ū_z·A₀ − ū_x·A₂, ū_x·A₁ − ū_y·A₀)
    h = -g2
    m[3, :3] = h * (ry * a[2] - rz * a[1])
    m[4, :3] = h * (rz * a[0] - rx * a[2])
    m[5, :3] = h * (rx * a[1] - ry * a[0])
    # I + g₂·dt·[ū]×², [ū]×² = ūūᵀ − I for the unit ū
    np.multiply(g2 * dt, ref[:, None] * ref[None, :], out=m[3:, 3:])
    diagonal = 1.0 - g2 * dt
    for i in range(3, 6):
        m[i, i] += diagonal
    # −dt·(b_r × ū) = dt·(ū × b_r), the known part of u⁻
    known = dt * _cross(ref, rest_bias.T)
    c = np.empty((6, len(dt)))
    c[:3] = g1 * direction.T + keep * known
    c[3:] = g2 * _cross(ref, direction.T - known)
    return m.transpose(2, 0, 1), c.T


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Return the cross products u × v (3, N) of vectors u and v given as components (3, N)."""
    return np.stack([u[1] * v[2] - u[2] * v[1],
                     u[2] * v[0] - u[0] * v[2],
                     u[0] * v[1] - u[1] * v[0]])


def _scalar_recursion(beta: np.ndarray, c: np.ndarray) -> np.ndarray:
    """
    Return x with x(k) = β(k)·x(k−1) + c(k), x(−1) = 0, for every column of c (N, n).

    One bidiagonal system with n right-hand sides (LAPACK dtbtrs), as in linear_recursion.
    """
    if len(c) == 0:
        return np.zeros(c.shape)
    band = np.zeros((2, len(c)), order='F')
    band[1, :-1] = -beta[1:]
    x, info = lapack.dtbtrs(band, c, uplo='L', diag='U')
    if info != 0:
        raise np.linalg.LinAlgError(f'dtbtrs failed with info={info}')
    return x


def _tilt(u: np.ndarray) -> np.ndarray:
    return np.arctan2(u[:, 1], u[:, 2])


class TiltKalman(_TiltEstimator):
    """
    Estimate the tilt (rad) and the gyro bias (rad/s) with the filter of this module.

    On the first sample (and after a stamp gap) u is seeded with the accelerometer
    direction; b starts at (gyro_bias, 0, 0) and is kept across gaps and parameter changes.
    """

    def __init__(self, params: KalmanParams | None = None) -> None:
        super().__init__(params if params is not None else KalmanParams())

    def reset(self) -> None:
        """Restart: forget the up direction and the learned bias."""
        super().reset()
        self._lowpass = np.zeros(3)
        self._rest_lowpass = np.zeros(6)
        self._clock = 0.0
        self._last_motion = 0.0
        self._rest_count = 0
        self._rest_bias = np.array([self.params.gyro_bias, 0.0, 0.0])
        self._reference = np.zeros(3)
        self._power = 0.0
        self._count = 0
        self._state = np.zeros(6)
        self._state[3] = self.params.gyro_bias

    @property
    def gyro_bias(self) -> tuple[float, float, float]:
        """Return the estimated gyro bias (rad/s, x y z)."""
        return tuple(float(b) for b in self._state[3:])

    def update(self, t: float, gyro: Sequence[float], accel: Sequence[float]) -> float | None:
        """Filter one sample (t s, gyro rad/s, accel m/s², x y z); return θ (rad) or None."""
        if not is_finite(t, *gyro, *accel):
            self.skipped.nonfinite += 1
            return None
        p = self.params
        a = (accel[0], accel[1] - p.accel_bias_y, accel[2] - p.accel_bias_z)
        if a == (0.0, 0.0, 0.0):
            self.skipped.zero_accel += 1
            return None
        step = self._step(t)
        if step is None:
            return None
        kind, dt = step
        steps = np.array([kind], dtype=np.int8)
        dts, w = np.array([dt]), np.array([gyro], dtype=float)
        a_kept = np.array([a], dtype=float)
        f, excess2 = _measurements(np.array([accel], dtype=float), p)
        m, c = _power_coefficients(steps, dts, excess2, p)
        self._power = m[0, 0, 0] * self._power + c[0, 0]
        power = np.array([self._power])
        self._count = 1 if kind != Step.OK else self._count + 1
        count = np.array([float(self._count)])
        beta, c = _rest_lowpass_coefficients(steps, dts, w, a_kept, p)
        self._rest_lowpass = beta[0] * self._rest_lowpass + c[0]
        lowpass = self._rest_lowpass[None, :]
        self._clock += dt
        still = bool(_still(steps, w, a_kept, lowpass, p)[0])
        if not still:
            self._last_motion = self._clock
        rest = still and self._clock - self._last_motion >= p.rest_time
        self._rest_count += rest
        gain = _rest_bias_gain(np.array([rest]), np.array([float(self._rest_count)]), dts, p)
        self._rest_bias = (1.0 - gain[0]) * self._rest_bias + gain[0] * lowpass[0, :3]
        rest_bias = self._rest_bias[None, :]
        g, rotation = _inputs(steps, dts, w, rest_bias, power, count, p)
        m, c = _lowpass_coefficients(steps, dts, w, rotation, f, p)
        self._lowpass = m[0] @ self._lowpass + c[0]
        f = self._lowpass[None, :]
        m, c = _reference_coefficients(steps, g, rotation, f)
        self._reference = m[0] @ self._reference + c[0]
        m, c = _main_coefficients(steps == Step.OK, dts, g.angle, g.bias, rotation, f,
                                  self._reference[None, :], rest_bias)
        _rest_coupling(m, c, gain, lowpass[:, :3])
        self._state = m[0] @ self._state + c[0]
        return float(_tilt(self._state[None, :3])[0])

    @classmethod
    def batch(cls, t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
              params: KalmanParams | None = None) -> np.ndarray:
        """Return θ (rad) for every sample, NaN where skipped; see :meth:`update`."""
        return cls.batch_states(t, gyro, accel, params)[0]

    @classmethod
    def batch_states(cls, t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
                     params: KalmanParams | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Return θ (N,) rad and the bias estimate (N, 3) rad/s, NaN where skipped."""
        p = params if params is not None else KalmanParams()
        t = np.asarray(t, dtype=float)
        gyro = np.asarray(gyro, dtype=float)
        accel = np.asarray(accel, dtype=float)
        angle = np.full(len(t), np.nan)
        bias = np.full((len(t), 3), np.nan)
        a = accel - np.array([0.0, p.accel_bias_y, p.accel_bias_z])
        finite = np.isfinite(t) & np.all(np.isfinite(gyro), 1) & np.all(np.isfinite(accel), 1)
        used = np.flatnonzero(finite & np.any(a != 0.0, axis=1))
        steps, dt = classify_steps(t[used], p.sample_time, p.max_gap)
        kept_mask = steps <= Step.RESTART
        kept = used[kept_mask]
        steps, dt = steps[kept_mask], dt[kept_mask]
        f, excess2 = _measurements(accel[kept], p)
        power = linear_recursion(*_power_coefficients(steps, dt, excess2, p))[:, 0]
        count = counts(steps)
        w = gyro[kept]
        beta, c = _rest_lowpass_coefficients(steps, dt, w, a[kept], p)
        lowpass = _scalar_recursion(beta, c)
        clock = np.cumsum(dt)
        still = _still(steps, w, a[kept], lowpass, p)
        last_motion = np.maximum.accumulate(np.where(still, -np.inf, clock))
        rest = still & (clock - last_motion >= p.rest_time)
        gain = _rest_bias_gain(rest, np.cumsum(rest).astype(float), dt, p)
        c = gain[:, None] * lowpass[:, :3]
        b0 = np.array([p.gyro_bias, 0.0, 0.0])
        if len(c):
            c[0] += (1.0 - gain[0]) * b0   # b_r(−1) = b₀
        rest_bias = _scalar_recursion(1.0 - gain, c)
        g, rotation = _inputs(steps, dt, w, rest_bias, power, count, p)
        f = linear_recursion(*_lowpass_coefficients(steps, dt, w, rotation, f, p))
        reference = linear_recursion(*_reference_coefficients(steps, g, rotation, f))
        ok = steps == Step.OK
        state = np.empty((len(kept), 6))
        previous = np.concatenate([np.zeros(3), b0])   # x(−1) = (0, b₀)
        # in chunks, so that the (chunk, 6, 6) coefficients stay in the processor's cache
        for start in range(0, len(kept), CHUNK):
            part = slice(start, start + CHUNK)
            m, c = _main_coefficients(ok[part], dt[part], g.angle[part], g.bias[part],
                                      rotation[part], f[part], reference[part],
                                      rest_bias[part])
            _rest_coupling(m, c, gain[part], lowpass[part, :3])
            state[part] = linear_recursion(m, c, previous)
            previous = state[part][-1]
        angle[kept] = _tilt(state[:, :3])
        bias[kept] = state[:, 3:]
        return angle, bias
