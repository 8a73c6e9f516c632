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
tilt error of about T_f·b_x (rad) on a sensor that never rests. So before the first rest
b_r,x follows the learned b_x with the time constant T_b (bias_follow_time); b_r,y and
b_r,z stay as they are until a rest: following them too closed their loop through the
pre-filter, which ran off over 20 minutes of sweeps about x. (For motion about x a y or z
bias turns u out of the tilt plane, which the tilt feels only to second order; with pitch
it feels them to first order in sin(pitch).)

ū is a reference up direction from a stage without the learned bias (the propagation A_r
with a scalar Kalman gain, on â): it linearises the bias term. The bias component along ū
does not change the tilt and is never corrected.

Implementation: the whole recursion is one scalar function per sample
(:mod:`minseg_tilt.core.kalman_kernel`), compiled by numba when it is installed and plain
Python otherwise (:mod:`minseg_tilt.core.compiled`). ``update`` calls it once, ``batch``
loops it over the arrays, so both give the same numbers. What depends on dt alone (the
exponentials of the low passes, the steady-state gains) is computed once per distinct dt.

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

k₁ = √(q_g/r + 2√(q_b/r)), k₂ = √(q_b/r) (1/s and 1/s²), g₁ = 1 − exp(−k₁·dt), g₂ = k₂·dt,
with g₂·dt at most 2(2 − g₁) − 4√(1 − g₁), the bias gain a discrete steady state pairs with
g₁ (Kalata 1984): about k₁²dt²/2, above k₂·dt², so with the defaults it binds only at steps
of about 2 s or more, and the loop is stable at any step (k₂·dt alone breaks it beyond steps
of about 6.6 s).
After a seed, until these take over, the growing-memory gains of an unknown constant angle
and bias are used (what a Kalman filter with an unbounded initial covariance does). A seed
also forgets P_c (below): the angle a clip left unknown before a gap is not the seed's.
A sample with a gyro axis at its full scale (Task 7) carries an unknown rate, at least
the full scale: it is integrated as read (the best lower bound; restarting from the raw
accelerometer, as this filter did before, costs far more in the shaking that clips a gyro),
the bias is not corrected on it, and the angle it missed, about (full scale·dt)² per
clipped sample, is added to P_c (rad²), an uncertainty that the accelerometer, weighted by
its noise and the disturbance power s, then works off: the pre-filter and the correction
take at least the gain P_c/(P_c + (N_a²/dt + s)/g²) until P_c is spent. With
gyro_full_scale = 0 (a gyro whose range is not known) the clipping level of each side of
each axis is found from the data, above 125 °/s (the smallest full scale MEMS gyros have):
its largest reading read three times in a row exactly (a gyro that puts out raw counts),
or its peak come back to in five flat runs within 0.5 % of it, each entered by a leap (a
gyro that puts out calibrated rates, whose clipped readings wander: RepoIMU's T-stick);
the level is 0.5 % below that peak, and readings from there on count as clipped (the
kernel's module says why the leap tells a clip from a swing). A step more than 1.5
times the stream's usual one dt_n (a running median of dt) lost samples: the rate read at
its end is integrated over all of it, and over the part not sampled a rate that changed by
Δω across the step errs by up to |Δω|·(dt − dt_n)/2, whose square P_c takes as well.

Bias observability from motion: a gyro's scale-factor and cross-axis error σ_s (fraction
of the rate; MPU-6050 datasheet ±3 %) makes the rate error σ_s·|ω| while the sensor turns,
which the accelerometer correction cannot tell from a bias. The motion gain g₂ is weighted
by P_b / (P_b + σ_s²·|ω − b_r|²), where P_b (rad²/s²) is what is not known of the bias:
σ_b0² before any rest (datasheet zero-rate tolerance, 20 °/s), shrunk by every rest sample
(a measurement of the bias with the gyro's per-sample noise N_g²/dt) and grown by the bias
random walk K_b²·dt. A sensor that rested knows its bias and does not unlearn it while it
turns fast (BROAD 28, 32: the learned bias drifted by 0.5–1 °/s there); one that never
rests (the Song trials) keeps learning it from motion.

The drift check: q_g is the gyro at rest, and in motion its scale, cross-axis and
integration errors can make the gyro-propagated frame wander from gravity far faster. At
the end of every 1 s block the pre-filter f, expressed in a frame turned by the gyro since
the seed, is compared with its direction 8 and 32 blocks before; a disturbance that comes
and goes moves it about as much at either lag, a drift of the frame 4 times as much (a
random walk) or more at the longer one. Where the mean square at 32 s is more than 3 times
that at 8 s (once 32 such pairs have been seen), the gains take q_g·F² instead, F the
drift_noise_factor (10; 1 = off): the accelerometer is followed faster while the gyro is
seen to drift (BROAD's rotation trials; the kernel's module gives the reasons for the
constants).

The gyro's scale factor, learned from the accelerometer: the filter turns by (1 + m)·(ω − b_r)
and learns m, the gyro's scale-factor error (σ_s, 3 % on the MPU-6050 datasheet, its prior
standard deviation), as a parameter: it carries J = ∂u/∂m through the recursion (through the
pre-filter too) and takes the accelerometer as a measurement of it,
a/g = u + J·(m_true − m) + noise, in a scalar Kalman update of m and its variance P_m that
moves u and f by J·Δm as well. A tilting sensor makes J large; a still one, or one turning
about the up axis, leaves m alone. The disturbance is not white: its power s (m²/s⁴) counts
as s·2τ_c/dt a sample (τ_c its correlation time, cross-validated), so translation, taps and
vibration teach the scale slowly (s holds the white noise too: a faster rate learns more
slowly). m stays within 3·σ_s (and ±50 %) and is a constant of the sensor (P_m only
shrinks; a live change of σ_s or τ_c learns it anew). J leaves out the bias loop's answer
to m, and m and b have no cross-covariance; at a steady rate a bias and a scale read alike,
so before the first rest, while the bias is learned from motion, m waits T_b
(bias_follow_time; with T_b = 0, for a rest). A clipped sample resets J and teaches
nothing, the angle P_c a clip left unknown counts as noise in m's update, and a clipping
level found from the data restores m and P_m to what they were before the readings that
revealed it (the side's first flat run at a peak of 125 °/s or more), in every side's
snapshot taken since.
What it learns is the gyro's scale against the
accelerometer's: on BROAD −0.15 … +0.25 % (BROAD 21: 1.20° → 0.95°), on the Song MPU-6050
+2.5 % on pitch_slow (1.33° → 0.84°) but −0.84 % on roll_slow, where the accelerometer's own
angle reads 2 % short of the encoder (0.64° → 0.92°) until the accelerometer's own gains
are learned (+0.08 % and 0.66° with them).

The accelerometer's own per-axis gains: the filter reads a as (1 + δ)·a (each axis) and
learns δ (prior σ_a, 3 % on the MPU-6050 datasheet) from the size of the specific force
averaged over blocks of 2 s in the gyro-propagated frame, F = Σ A·m / n. For any motion
whose velocity stays bounded the body's own accelerations average out there, so |F| = 1
(in g) with the right gains, whatever the motion; 1 − |F|² = H·Δδ, H_i = 2·F·G_i (G_i
the block's average of A·e_i·r_i, r the reading), is a scalar Kalman update of δ and its
3 × 3 covariance once a block, its noise the white noise of F, 2·N_a²/(g²·T), and the
spread of |m| over the block (the size of the motion's accelerations along gravity). A
block with a clipped sample or a seed teaches nothing; δ stays within 3·σ_a and is a
constant of the sensor (a live change of σ_a learns it anew). Song roll_slow needs it: its
accelerometer reads a_y/a_z 3 % apart, which the gyro scale learning took for the gyro's
(0.956° → 0.662°).
"""

from collections.abc import Sequence
import dataclasses
import math

from minseg_tilt.core import kalman_kernel as kernel
from minseg_tilt.core.compiled import COMPILED
from minseg_tilt.core.estimators import _TiltEstimator
from minseg_tilt.core.scaling import SATURATION_FRACTION, STANDARD_GRAVITY
from minseg_tilt.core.timing import classify_steps, finite_samples, is_finite, Step
import numpy as np

# MPU-6050 datasheet (PS-MPU-6000A rev 3.4): rate noise spectral density 0.005 °/s/√Hz,
# accelerometer power spectral density 400 µg/√Hz.
MPU6050_GYRO_NOISE_DENSITY = math.radians(0.005)              # rad/s/√Hz
MPU6050_ACCEL_NOISE_DENSITY = 400e-6 * STANDARD_GRAVITY      # m/s²/√Hz
MPU6050_GYRO_FULL_SCALE = math.radians(250.0)                # rad/s, the lab's ±250 °/s
# datasheet: sensitivity scale factor tolerance ±3 % (cross-axis sensitivity ±2 %)
MPU6050_GYRO_SCALE_ERROR = 0.03
# datasheet: accelerometer sensitivity initial calibration tolerance ±3 % (each axis)
MPU6050_ACCEL_GAIN_ERROR = 0.03
# datasheet: initial zero-rate output tolerance ±20 °/s (the bias before any calibration)
MPU6050_GYRO_BIAS_TOLERANCE = math.radians(20.0)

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
    'bias_follow_time': (0.0, 3600.0),         # s; 0 = the rest bias only from rests
    'accel_disturbance_time': (0.0, 100.0),    # s
    'disturbance_window': (0.0, 100.0),        # s
    'gyro_scale_error': (0.0, 1.0),            # fraction; 0 = bias always observable
    'gyro_bias_sigma': (0.0, 35.0),            # rad/s
    'gyro_full_scale': (0.0, 100.0),           # rad/s; 0 = not known
    'gravity': (1.0, 100.0),                   # m/s²
    'gyro_bias': (-35.0, 35.0),                # rad/s, initial x bias
    'accel_bias_y': (-160.0, 160.0),           # m/s²
    'accel_bias_z': (-160.0, 160.0),           # m/s²
    'sample_time': (0.0, 10.0),                # s
    'max_gap': (0.001, 3600.0),                # s
    'scale_correlation_time': (0.0, 100.0),    # s; 0 = the gyro's scale is not learned
    'drift_noise_factor': (1.0, 1000.0),       # 1 = the drift check is off
    'accel_gain_error': (0.0, 0.3),            # fraction; 0 = the gains are not learned
}


@dataclasses.dataclass(frozen=True)
class KalmanParams:
    """Tuning of the tilt Kalman filter, in physical units; assign a new one to retune live."""

    gyro_noise_density: float = MPU6050_GYRO_NOISE_DENSITY     # rad/s/√Hz, N_g
    gyro_bias_walk: float = 2e-5                               # rad/s/√s, K_b (crossval)
    accel_noise_density: float = MPU6050_ACCEL_NOISE_DENSITY   # m/s²/√Hz, N_a
    accel_lowpass_time: float = 1.2                            # s, T_f (crossval); 0 = off
    rest_gyro_threshold: float = math.radians(2.0)             # rad/s, ω_r; 0 = never at rest
    rest_accel_threshold: float = 0.5                          # m/s², a_r
    rest_time: float = 1.5                                     # s, T_r
    rest_filter_time: float = 0.5                              # s, T_l
    bias_follow_time: float = 20.0                             # s, T_b (crossval); 0 = off
    accel_disturbance_time: float = 0.0                        # s, T_d; 0 = no gating
    disturbance_window: float = 1.0                            # s, T_w
    gyro_scale_error: float = MPU6050_GYRO_SCALE_ERROR         # σ_s, fraction of the rate
    gyro_bias_sigma: float = MPU6050_GYRO_BIAS_TOLERANCE       # rad/s, σ_b0
    gyro_full_scale: float = MPU6050_GYRO_FULL_SCALE           # rad/s; 0 = not known
    gyro_clip_detection: bool = True   # with gyro_full_scale 0: find the clipping level
    gravity: float = STANDARD_GRAVITY                          # m/s², g
    gyro_bias: float = 0.0        # rad/s, the x bias the filter starts from (lab Prep. 8)
    accel_bias_y: float = 0.0     # m/s², subtracted from a_y (lab Task 11)
    accel_bias_z: float = 0.0     # m/s², subtracted from a_z
    sample_time: float = 0.0      # s; the lab's Ts, or 0 to take dt from the stamps
    max_gap: float = 0.5          # s; a longer stamp gap is not integrated
    scale_correlation_time: float = 30.0   # s, τ_c (crossval); 0 = scale not learned
    drift_noise_factor: float = 10.0   # on N_g where the gyro frame drifts (crossval); 1 = off
    accel_gain_error: float = MPU6050_ACCEL_GAIN_ERROR   # σ_a, fraction; 0 = not learned

    def __post_init__(self) -> None:
        for name, (low, high) in KALMAN_RANGES.items():
            value = getattr(self, name)
            if not (low <= value <= high):
                raise ValueError(f'{name} must be in [{low}, {high}], got {value}')


def coefficients(p: KalmanParams) -> np.ndarray:
    """Return the flat coefficient array of the kernel (minseg_tilt.core.kalman_kernel)."""
    c = np.empty(kernel.COEFFICIENT_SIZE)
    c[kernel.GYRO_NOISE] = p.gyro_noise_density
    c[kernel.BIAS_WALK] = p.gyro_bias_walk
    c[kernel.ACCEL_NOISE] = p.accel_noise_density
    c[kernel.LOWPASS_TIME] = p.accel_lowpass_time
    c[kernel.REST_GYRO] = p.rest_gyro_threshold
    c[kernel.REST_ACCEL] = p.rest_accel_threshold
    c[kernel.REST_TIME] = p.rest_time
    c[kernel.REST_FILTER] = p.rest_filter_time
    c[kernel.DISTURBANCE_TIME] = p.accel_disturbance_time
    c[kernel.WINDOW] = max(p.disturbance_window, 1e-9)
    c[kernel.SATURATION] = p.gyro_full_scale * SATURATION_FRACTION
    c[kernel.GRAVITY] = p.gravity
    c[kernel.ACCEL_BIAS_Y] = p.accel_bias_y
    c[kernel.ACCEL_BIAS_Z] = p.accel_bias_z
    c[kernel.SCALE_ERROR] = p.gyro_scale_error
    c[kernel.CLIP_DETECTION] = float(p.gyro_clip_detection)
    c[kernel.FOLLOW_TIME] = p.bias_follow_time
    c[kernel.SCALE_CORRELATION] = p.scale_correlation_time
    c[kernel.DRIFT_NOISE_FACTOR] = p.drift_noise_factor
    c[kernel.GAIN_ERROR] = p.accel_gain_error
    return c


def initial_state(p: KalmanParams) -> np.ndarray:
    """Return the state before the first sample: b = b_r = (gyro_bias, 0, 0), all else 0."""
    x = np.zeros(kernel.STATE_SIZE)
    x[kernel.B] = x[kernel.REST_BIAS] = p.gyro_bias
    x[kernel.BIAS_VAR] = p.gyro_bias_sigma ** 2
    x[kernel.DRIFT_FACTOR] = 1.0
    start_scale(x, p.gyro_scale_error)
    start_accel_gains(x, p.accel_gain_error)
    return x


def start_accel_gains(x, gain_error: float) -> None:
    """Set δ = 0 and P_δ = σ_a²·I (σ_a = gain_error) in state x."""
    for i in range(3):
        x[kernel.GAIN + i] = 0.0
        for j in range(3):
            x[kernel.GAIN_VAR + 3 * i + j] = gain_error ** 2 if i == j else 0.0


def start_scale(x, scale_error: float) -> None:
    """Set m = 0 and P_m = σ_s² (σ_s = scale_error) in state x, and in its clip snapshots."""
    saved = range(kernel.SCALE_SAVED, kernel.SCALE_SAVED + 2 * kernel.SIDES, 2)
    for index in (kernel.SCALE, *saved):
        x[index] = 0.0
    for index in (kernel.SCALE_VAR, *(i + 1 for i in saved)):
        x[index] = scale_error ** 2


def warm_up() -> None:
    """Compile the kernel (or load it from numba's cache) by filtering two samples."""
    t = np.array([0.0, 0.01])
    gyro, accel = np.zeros((2, 3)), np.array([[0.0, 0.0, STANDARD_GRAVITY]] * 2)
    TiltKalman.batch(t, gyro, accel)
    f = TiltKalman()
    for sample in zip(t.tolist(), gyro.tolist(), accel.tolist()):
        f.update(*sample)


class TiltKalman(_TiltEstimator):
    """
    Estimate the tilt (rad) and the gyro bias (rad/s) with the filter of this module.

    On the first sample (and after a stamp gap) u is seeded with the accelerometer
    direction; b starts at (gyro_bias, 0, 0) and is kept across gaps and parameter changes.
    """

    def __init__(self, params: KalmanParams | None = None) -> None:
        super().__init__(params if params is not None else KalmanParams())

    @property
    def params(self) -> KalmanParams:
        """Return the tuning; assigning a new one retunes the filter from the next sample."""
        return self._params

    @params.setter
    def params(self, value: KalmanParams) -> None:
        old = getattr(self, '_params', None)
        self._params = value
        self._coefficients = coefficients(value)
        if not COMPILED:
            self._coefficients = self._coefficients.tolist()
        if hasattr(self, '_state'):
            self._state[kernel.CACHE_DT] = 0.0   # what depended on the old tuning
            self._state[kernel.CENTER] = 0.0
            self._state[kernel.NOMINAL_STEP] = 0.0   # sample_time may set another step
            if self._state[kernel.DRIFT_FACTOR] != 1.0:   # a drift found: the new factor
                self._state[kernel.DRIFT_FACTOR] = value.drift_noise_factor
            if (old.gyro_scale_error, old.scale_correlation_time) != (
                    value.gyro_scale_error, value.scale_correlation_time):
                # the scale is learned anew under the new prior (or not at all), and a clip
                # found later restores that start, not the old scale
                start_scale(self._state, value.gyro_scale_error)
            if old.accel_gain_error != value.accel_gain_error:
                start_accel_gains(self._state, value.accel_gain_error)

    def reset(self) -> None:
        """Restart: forget the up direction and the learned bias."""
        super().reset()
        self._state = initial_state(self.params)
        if not COMPILED:
            self._state = self._state.tolist()

    @property
    def gyro_bias(self) -> tuple[float, float, float]:
        """Return the estimated gyro bias (rad/s, x y z)."""
        return tuple(float(b) for b in self._state[kernel.B:kernel.B + 3])

    @property
    def gyro_scale(self) -> float:
        """Return m, the gyro's learned scale-factor error (the rate is (1 + m)·(ω − b_r))."""
        return float(self._state[kernel.SCALE])

    @property
    def accel_gains(self) -> tuple[float, float, float]:
        """Return δ, the accelerometer's learned gain errors (x y z; a is read as (1 + δ)·a)."""
        return tuple(float(d) for d in self._state[kernel.GAIN:kernel.GAIN + 3])

    def update(self, t: float, gyro: Sequence[float], accel: Sequence[float]) -> float | None:
        """Filter one sample (t s, gyro rad/s, accel m/s², x y z); return θ (rad) or None."""
        gx, gy, gz = gyro
        ax, ay, az = accel
        if not is_finite(t, gx, gy, gz, ax, ay, az):
            self.skipped.nonfinite += 1
            return None
        p = self.params
        if ax == 0.0 and ay == p.accel_bias_y and az == p.accel_bias_z:
            self.skipped.zero_accel += 1
            return None
        step = self._step(t)
        if step is None:
            return None
        kind, dt = step
        return kernel.step(self._state, self._coefficients, kind == Step.OK, dt,
                           float(gx), float(gy), float(gz),
                           float(ax), float(ay), float(az))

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
        zero = ((accel[:, 0] == 0.0) & (accel[:, 1] == p.accel_bias_y)
                & (accel[:, 2] == p.accel_bias_z))
        used = np.flatnonzero(finite_samples(t, gyro, accel) & ~zero)
        steps, dt = classify_steps(t[used], p.sample_time, p.max_gap)
        filtered = steps <= Step.RESTART   # seeds and integrated steps
        kept, ok, dt = used[filtered], steps[filtered] == Step.OK, dt[filtered]
        # every sample filtered (the usual case): the arrays are used as they are, no copies
        every = len(kept) == len(t)
        gyro_kept = gyro if every else gyro[kept]
        accel_kept = accel if every else accel[kept]
        x, c = initial_state(p), coefficients(p)
        out_angle, out_bias = np.empty(len(kept)), np.empty((len(kept), 3))
        if COMPILED:
            kernel.run(x, c, ok, dt, np.ascontiguousarray(gyro_kept),
                       np.ascontiguousarray(accel_kept), out_angle, out_bias)
        else:
            x, c = x.tolist(), c.tolist()
            for i, (ok_i, dt_i, (gx, gy, gz), (ax, ay, az)) in enumerate(zip(
                    ok.tolist(), dt.tolist(), gyro_kept.tolist(), accel_kept.tolist())):
                out_angle[i] = kernel.step(x, c, ok_i, dt_i, gx, gy, gz, ax, ay, az)
                out_bias[i] = x[kernel.B:kernel.B + 3]
        if every:
            return out_angle, out_bias
        angle = np.full(len(t), np.nan)
        bias = np.full((len(t), 3), np.nan)
        angle[kept] = out_angle
        bias[kept] = out_bias
        return angle, bias
