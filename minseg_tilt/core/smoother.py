"""
Fixed-interval smoother: the tilt (rad) of a whole recording from every sample around it.

Two passes of the causal Kalman filter (:class:`minseg_tilt.core.kalman.TiltKalman`) run
over the samples it keeps, one forward, one time-reversed: stamps t → −t in reverse order,
gyro rate ω → −ω, and the rate of the step from sample k + 1 back to k is ω(k + 1), the one
the forward pass integrates over that interval (feeding ω(k) instead puts the backward pass
a whole step, θ̇·dt, behind the motion). They give the smoothed tilt in three steps, the
structure of the vqf package's offlineVQF (VQF: Laidig and Seel 2023) with the project's
own filter:

1. **the gyro bias of both directions**: each pass's learned bias b (3 axes, read from the
   kernel after every sample, :func:`run_pass`), combined by inverse variance,
   b = (V_b·b_f + V_f·b_b)/(V_f + V_b) (:func:`_smoothed_bias`), V what the pass's rests
   (the kernel's P_b) and its motion since its seed told it (:func:`_bias_variances`): a
   pass that has rested, or has learned longer, carries the bias (BROAD 05: its window
   starts and ends in motion);
2. **the accelerometer path forward and backward** (:func:`zero_phase_tilt`): in the frame
   the gyro less that bias propagates, the specific force goes through the causal
   filter's accelerometer path H(s) = (k₁s + k₂)/((T_f·s + 1)(s² + k₁s + k₂)) (its
   pre-filter T_f and its angle-and-bias loop, gains k₁, k₂ of the datasheet figures)
   forward and then backward in time. The result has zero phase and magnitude |H|²: the
   causal filter's rejection of the accelerometer's disturbance twice over, without its
   lag. (Averaging a forward and a backward estimate instead, the two-filter form this
   module used before, gives Re H: zero phase too, but only the roll-off of one pass.)
   A gap restarts it. A clipped gyro rate (Task 7) is integrated as read, and the angle it
   may have missed raises the path's gains as the causal filter's clip uncertainty does;
   so does the turn a step that lost samples left unread
   (:func:`minseg_tilt.core.kalman_kernel.unread_turns`);
3. **inside a run of clipped samples** neither direction knows the rotation: there the
   smoothed angle is the Brownian bridge between the smoothed angles at the run's two ends
   of the rate the gyro did not read (a random walk): the read rate's turn plus the linear
   interpolation of what it missed (:func:`_bridge`); a run at a stretch's end is carried
   from its one end by the read rate.

Its standard deviation (rad) comes from the two passes. Each pass's angle variance (rad²)
follows the filter's per-axis model (the angle with a random-walk gyro bias, observed by
the accelerometer direction) in closed form, as the filter's gains do:

* steady state P_ss = r·k₁, r = (N_a/g)² (rad²·s), k₁ = √(q_g/r + 2√(q_b/r)) (1/s), the
  continuous-time Riccati solution for q_g = N_g², q_b = K_b²;
* after a seed (the first sample, a restart after a gap) the variance of an unknown
  constant angle and bias fitted to n samples of variance r/dt, 2(2n − 1)/(n(n + 1))·r/dt;
* after a sample with a clipped gyro axis (the filter takes the accelerometer's direction
  there, variance r/dt) that variance decaying as the steady-state loop of the model
  corrects it, (r/dt)·e(t)², e(t) of :func:`recovery`, added to the larger of the two
  above.

The filter's adaptive parts are not in that model, and the time-reversed recording does
not give them the mirror image of the forward pass. Each pass's own state adds its
"drift" (:func:`_drift_variances`):

* what it does not know of the gyro bias, P_b·m/(P_b + m): m = σ_s²·⟨|ω|²⟩ what motion
  tells (the scale error the filter weighs its motion learning against), sized by the
  passes' bias disagreement ⟨(b_b − b_f)²⟩ and turned into angle by 1/k₁²;
* the lag of its accelerometer pre-filter, (T_f·(b_x − b_r,x))², which turns with the rest
  bias b_r while the learned bias b already knows better (a pass that never rested).

The datasheet noise figures give the variance's shape, not its size: motion and a real
sensor's errors are far larger than white noise of density N_a. The size is measured from
the data by covariance matching on the one quantity whose variance the model predicts
without a truth, the disagreement d = wrap(θ_b − θ_f), of variance P_f + P_b: the model's
variances are scaled by c = ⟨d²⟩/⟨P_f + P_b⟩ averaged over CONSISTENCY_WINDOW filter time
constants 1/k₁ about each sample, and never below the datasheet (c ≥ 1); the drift terms
are added, and the two passes' variances combine as information adds,
P = P_f·P_b/(P_f + P_b). An error both directions share does not show in d: the
accelerometer's disturbance (motion, taps, vibration) around the sample. For it the
variance gets the zero-phase path's own variance for white accelerometer noise of the
power the data show (:func:`zero_phase_variance`), the residual ε = θ_a − θ (θ_a =
atan2(a_y, a_z) less the offsets) averaged over the same window, r' = ⟨ε²⟩·dt (rad²·s).
Where the disturbance is white it is counted in both terms (σ is then conservative). The
passes learn the gyro's scale factor against the accelerometer (m, the kernel's); which of
the two sensors holds the angle's true scale no sensor tells, so (m·θ)² is added (m the
RMS of the passes' last estimates; a rule of thumb, θ counted from the level). The
passes also learn the accelerometer's per-axis gains (the kernel's δ, constants of the
sensor): the mean of what the two learned by their ends corrects the specific force of
the whole recording before the accelerometer path. A wrong accelerometer offset, or a
scale or timing error of the reference itself, is in none of these.

A gyro whose full scale is not configured (gyro_full_scale 0) has its clipping level
found once over the whole recording (:func:`recording_clip_level`) for both passes: the
filter's causal search would let the reversed pass, whose past differs, find a level where
the gyro never clipped.

Every step sees exactly the samples the forward filter keeps (finite, non-zero
acceleration, a usable stamp: :mod:`minseg_tilt.core.timing`), so gaps, non-positive steps
and non-finite samples are handled as the filter handles them; a sample the forward
filter does not estimate is NaN in every output.
"""

from dataclasses import dataclass, replace
import math

from minseg_tilt.core import kalman_kernel as kernel
from minseg_tilt.core.compiled import COMPILED
from minseg_tilt.core.estimators import wrap_angle
from minseg_tilt.core.kalman import coefficients, initial_state, KALMAN_RANGES
from minseg_tilt.core.kalman import KalmanParams
from minseg_tilt.core.scaling import SATURATION_FRACTION
from minseg_tilt.core.timing import classify_steps, finite_samples, Step
import numpy as np

CONSISTENCY_WINDOW = 10.0  # filter time constants 1/k₁ over which ⟨d²⟩ is averaged
TINY = np.finfo(float).tiny


@dataclass(frozen=True)
class Smoothed:
    """The smoothed tilt (rad), its standard deviation (rad) and the two passes (rad)."""

    tilt: np.ndarray       # (N,) rad, NaN where no pass estimates the sample
    std: np.ndarray        # (N,) rad, 1 sigma
    forward: np.ndarray    # (N,) rad, the causal filter's estimate (recording_clip_level)
    backward: np.ndarray   # (N,) rad, the time-reversed filter's estimate


MIN_BANDWIDTH = 1e-6  # 1/s; k₁ of a model with neither gyro noise nor bias walk


def steady_state(params: KalmanParams) -> tuple[float, float]:
    """
    Return (r in rad²·s, k₁ in 1/s) of the per-axis angle-and-bias model of the filter.

    A model with neither gyro noise nor bias walk has no steady state (its filter keeps its
    growing memory); k₁ is then MIN_BANDWIDTH, which leaves the growing-memory variance.
    """
    r = (params.accel_noise_density / params.gravity) ** 2
    k2 = math.sqrt(params.gyro_bias_walk ** 2 / r)
    return r, max(math.sqrt(params.gyro_noise_density ** 2 / r + 2.0 * k2), MIN_BANDWIDTH)


def recovery(elapsed: np.ndarray, params: KalmanParams) -> np.ndarray:
    """
    Return e(t)/e₀ of the filter's angle error t = ``elapsed`` s after it was set to e₀.

    The steady-state loop of the angle-and-bias model, ė = −k₁·e − β, β̇ = k₂·e, from
    (e₀, 0): e(t) = e^(−k₁t/2)·(cosh γt − (k₁/2)·sinh(γt)/γ), γ = √(k₁²/4 − k₂) (real or
    imaginary; γ → 0 gives the critically damped 1 − k₁t/2). With γ real it is evaluated
    as its two decaying modes, ½(1 ∓ k₁/(2γ))·e^((−k₁/2 ± γ)t), which stay finite at any t.
    """
    r, k1 = steady_state(params)
    k2 = math.sqrt(params.gyro_bias_walk ** 2 / r)
    gamma = np.sqrt(complex(k1 * k1 / 4.0 - k2))
    t = np.asarray(elapsed, dtype=float)
    if abs(gamma) * max(float(np.max(t, initial=0.0)), 1.0) < 1e-9:
        return np.exp(-0.5 * k1 * t) * (1.0 - 0.5 * k1 * t)
    if gamma.imag == 0.0:
        g = gamma.real
        return (0.5 * (1.0 - 0.5 * k1 / g) * np.exp((g - 0.5 * k1) * t)
                + 0.5 * (1.0 + 0.5 * k1 / g) * np.exp((-g - 0.5 * k1) * t))
    w = gamma.imag   # underdamped: cosh(iwt) = cos(wt), sinh(iwt)/(iw) = sin(wt)/w
    return np.exp(-0.5 * k1 * t) * (np.cos(w * t) - 0.5 * k1 * np.sin(w * t) / w)


def pass_variance(since_seed: np.ndarray, since_clip: np.ndarray, dt: np.ndarray,
                  params: KalmanParams) -> np.ndarray:
    """
    Return one pass's model angle variance (rad²) per sample (see the module docstring).

    ``since_seed`` counts the samples since the pass was seeded (1 on the seed),
    ``since_clip`` is the time (s) since it last saw a clipped gyro rate (inf if never),
    ``dt`` the sample step (s).
    """
    r, k1 = steady_state(params)
    per_sample = r / dt
    n = np.maximum(since_seed, 1.0)
    fitted = per_sample * 2.0 * (2.0 * n - 1.0) / (n * (n + 1.0))
    clipped = np.isfinite(since_clip)
    left = np.zeros(len(dt))
    left[clipped] = per_sample[clipped] * recovery(since_clip[clipped], params) ** 2
    return np.maximum(r * k1, fitted) + left


def zero_phase_variance(noise: np.ndarray, params: KalmanParams) -> np.ndarray:
    """
    Return the angle variance (rad²) of :func:`zero_phase_tilt` for white accelerometer noise.

    ``noise`` is its PSD r' (rad²·s). The estimate is G + |H|²·(A − G) (G the gyro's angle,
    A the accelerometer's), so its error is |H|² of the accelerometer noise plus 1 − |H|²
    of the gyro's integrated noise (PSD q_g/ω² + q_b/ω⁴): P = r'·∫|H|⁴ dω/2π +
    ∫(1 − |H|²)²·(q_g/ω² + q_b/ω⁴) dω/2π, integrated numerically once.
    """
    r, k1 = steady_state(params)
    k2 = math.sqrt(params.gyro_bias_walk ** 2 / r)
    lowpass = params.accel_lowpass_time
    corner = max(k1, math.sqrt(k2), 1.0 / lowpass if lowpass > 0.0 else 0.0)
    omega = np.logspace(-6.0, 4.0, 4001) * corner        # rad/s
    s = 1j * omega
    response = (k1 * s + k2) / ((lowpass * s + 1.0) * (s * s + k1 * s + k2))
    gain = np.abs(response) ** 2                            # |H|²
    gyro = params.gyro_noise_density ** 2 / omega ** 2 + params.gyro_bias_walk ** 2 / omega ** 4

    def integral(values):   # ∫ dω/2π over ω ∈ (−∞, ∞) of an even function, dω = ω·d ln ω
        return 2.0 * float(np.trapezoid(values * omega, np.log(omega))) / (2.0 * math.pi)
    return (integral(gain ** 2) * np.asarray(noise, dtype=float)
            + integral((1.0 - gain) ** 2 * gyro))


def _since(event: np.ndarray, clock: np.ndarray) -> np.ndarray:
    """Return the time (s) since the last True of ``event`` (0 on it, inf before any)."""
    index = np.arange(len(event))
    last = np.maximum.accumulate(np.where(event, index, -1))
    return np.where(last >= 0, clock - clock[np.maximum(last, 0)], np.inf)


def _counts(start: np.ndarray) -> np.ndarray:
    """Return the number of samples (1 on a start) since the last True of ``start``."""
    index = np.arange(len(start))
    last = np.maximum.accumulate(np.where(start, index, -1))
    return np.where(last >= 0, index - last + 1, np.inf).astype(float)


def _window_mean(values: np.ndarray, weight: np.ndarray, half_width: int) -> np.ndarray:
    """Return Σ values / Σ weight over the samples within ``half_width`` of each sample."""
    def window_sum(x):
        total = np.concatenate([[0.0], np.cumsum(x)])
        index = np.arange(len(x))
        high = np.minimum(index + half_width + 1, len(x))
        low = np.maximum(index - half_width, 0)
        return total[high] - total[low]
    return window_sum(values) / np.maximum(window_sum(weight), np.finfo(float).tiny)


def smooth(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
           params: KalmanParams | None = None) -> Smoothed:
    """
    Return the smoothed tilt (rad) and its standard deviation (rad) of every sample.

    ``t`` (N,) are the stamps (s), ``gyro`` (N, 3) the rates (rad/s), ``accel`` (N, 3) the
    specific force (m/s²); ``params`` are the causal filter's parameters.
    """
    p = params if params is not None else KalmanParams()
    t = np.asarray(t, dtype=float)
    gyro = np.asarray(gyro, dtype=float)
    accel = np.asarray(accel, dtype=float)
    n = len(t)
    forward = np.full(n, np.nan)
    backward = np.full(n, np.nan)
    tilt = np.full(n, np.nan)
    std = np.full(n, np.nan)
    used = _usable(t, gyro, accel, p)
    p = recording_clip_level(gyro[used], p)
    ahead = run_pass(t[used], gyro[used], accel[used], p)
    # the backward pass runs on the samples the forward one estimates
    finite = np.isfinite(ahead.tilt)
    kept = used[finite]
    if len(kept) == 0:
        return Smoothed(tilt, std, forward, backward)
    ahead = PassRun(*(values[finite] for values in (
        ahead.tilt, ahead.bias, ahead.bias_var, ahead.rest_bias, ahead.bias_yz, ahead.scale)),
        ahead.accel_gains)
    forward[kept] = ahead.tilt
    tk, rate, a = t[kept], gyro[kept], accel[kept]
    seed, last, dt = _stretches(tk, p)
    rate_back = _step_rates(rate, last)
    reverse = slice(None, None, -1)
    behind = run_pass(-tk[reverse], -rate_back[reverse], a[reverse],
                      replace(p, gyro_bias=-p.gyro_bias))
    backward_kept = behind.tilt[reverse]
    backward[kept] = backward_kept
    # the accelerometer's gains are a constant of the sensor: what both passes learned over
    # the whole recording applies to all of it
    offsets = np.array([0.0, p.accel_bias_y, p.accel_bias_z])
    a = offsets + (a - offsets) * (1.0 + 0.5 * (ahead.accel_gains + behind.accel_gains))
    clipped_f = _clipped(rate, p)
    clipped_b = _clipped(rate_back, p)
    clock = np.cumsum(dt)
    model_f = pass_variance(_counts(seed), _since(clipped_f, clock), dt, p)
    # the backward pass starts at the last sample of each stretch (or the first finite one
    # before it: a pass that meets a gap skips the sample there)
    both = np.isfinite(backward_kept)
    start_b = both & ~np.append(both[1:] & ~last[:-1], False)
    model_b = pass_variance(_counts(start_b[reverse])[reverse],
                            _since(clipped_b[reverse], clock[-1] - clock[reverse])[reverse],
                            dt, p)
    model_b = np.where(both, model_b, model_f)   # a stand-in where there is none
    _, k1 = steady_state(p)
    half_width = max(1, int(round(0.5 * CONSISTENCY_WINDOW / k1 / float(np.median(dt)))))
    drift_f, drift_b = _drift_variances(ahead, behind, rate, both, half_width, p)
    disagreement = np.where(both, wrap_angle(backward_kept - ahead.tilt), 0.0)
    # covariance matching on the disagreement (module docstring)
    excess = _window_mean(np.where(both, disagreement ** 2, 0.0),
                          np.where(both, model_f + model_b, 0.0), half_width)
    scale = np.where(_window_mean(both.astype(float), np.ones(len(kept)), half_width) > 0.0,
                     np.maximum(excess, 1.0), 1.0)
    variance_f = scale * model_f + drift_f
    variance_b = scale * model_b + drift_b
    combined = np.where(both, variance_f * variance_b / (variance_f + variance_b), variance_f)
    # the tilt: the gyro less the bias of both passes, the accelerometer path both ways
    accel_tilt = np.arctan2(a[:, 1] - offsets[1], a[:, 2] - offsets[2])
    bias_variances = _bias_variances(
        (ahead.tilt, backward_kept), (_counts(seed), _counts(start_b[reverse])[reverse]),
        (ahead.bias_var, behind.bias_var[reverse]), accel_tilt,
        _motion_variance(rate, half_width, p), dt, half_width, p)
    bias = _smoothed_bias(ahead, behind, both, *bias_variances)
    # a clipped rate is integrated as read; what it missed, (F·dt)² a step, the
    # accelerometer works off (the disturbance power (|a| − g)² about each sample over T_w)
    excess = (np.linalg.norm(a - offsets, axis=1) - p.gravity) ** 2
    power = _window_mean(excess, np.ones(len(kept)),
                         max(1, int(round(0.5 * p.disturbance_window / float(np.median(dt))))))
    accel_var = (p.accel_noise_density ** 2 / dt + power) / p.gravity ** 2
    missed = np.empty(len(dt))
    kernel.unread_turns(rate, dt, seed, missed)
    missed += np.where(clipped_f, (p.gyro_full_scale * dt) ** 2, 0.0)
    tilt_kept = zero_phase_tilt(rate - bias, a - offsets, dt, seed, p, missed, accel_var)
    _bridge(tilt_kept, combined, clipped_f, np.cumsum(seed), clock, (rate - bias)[:, 0], dt,
            p)
    # the accelerometer's disturbance as the model sees it: white, of the residual's power
    residual = wrap_angle(accel_tilt - tilt_kept)
    power = _window_mean(residual ** 2, np.ones(len(kept)), half_width) * dt   # rad²·s
    combined += zero_phase_variance(power, p)
    # the gyro and the accelerometer disagree on the angle's scale by the m the passes
    # learned; which of the two is right no sensor tells: the angle is taken as uncertain by
    # m·θ (a rule of thumb: how an angle's scale error grows from the level, θ = 0)
    combined += (_learned_scale(ahead, behind) * tilt_kept) ** 2
    tilt[kept] = tilt_kept
    std[kept] = np.sqrt(combined)
    if len(kept) == 1 and p.sample_time <= 0.0:
        std[kept] = np.nan   # one reading and no step: its noise, N_a²/dt, is not known
    return Smoothed(tilt, std, forward, backward)


@dataclass(frozen=True)
class PassRun:
    """One run of the causal filter: tilt (rad), x biases (rad/s), rest bias variance."""

    tilt: np.ndarray        # (N,) rad, NaN where the filter skips the sample
    bias: np.ndarray        # (N,) rad/s, the learned x gyro bias b_x after the sample
    bias_var: np.ndarray    # (N,) rad²/s², P_b: what no rest has told of the bias
    rest_bias: np.ndarray   # (N,) rad/s, the rest bias b_r,x the pre-filter turns with
    bias_yz: np.ndarray     # (N, 2) rad/s, the learned y and z gyro biases
    scale: np.ndarray       # (N,) the learned gyro scale-factor error m (fraction)
    accel_gains: np.ndarray   # (3,) the accelerometer's gain errors δ after the last sample


def run_pass(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
             params: KalmanParams) -> PassRun:
    """
    Run the causal filter over finite, non-zero samples and return its per-sample figures.

    The tilt is ``TiltKalman.batch``'s to the last bit (the same kernel on the same steps,
    NaN where a stamp is not integrated); the bias and P_b are read from the kernel's state
    after each sample.
    """
    n = len(t)
    steps, dt = classify_steps(t, params.sample_time, params.max_gap)
    used = np.flatnonzero(steps <= Step.RESTART)
    out = ([np.full(n, np.nan) for _ in range(4)] + [np.full((n, 2), np.nan)]
           + [np.full(n, np.nan)])
    if len(used) == 0:
        return PassRun(*out, np.zeros(3))
    x, c = initial_state(params), coefficients(params)
    if not COMPILED:
        x, c = x.tolist(), c.tolist()
    figures = ([np.empty(len(used)) for _ in range(4)] + [np.empty((len(used), 2))]
               + [np.empty(len(used))])
    kernel.run_figures(x, c, steps[used] == Step.OK, dt[used],
                       np.ascontiguousarray(gyro[used]), np.ascontiguousarray(accel[used]),
                       *figures)
    for target, values in zip(out, figures):
        target[used] = values
    return PassRun(*out, np.array(x[kernel.GAIN:kernel.GAIN + 3], dtype=float))


def _learned_scale(ahead: PassRun, behind: PassRun) -> float:
    """Return the size of the gyro scale-factor error m (fraction) the passes learned, RMS."""
    learned = [run.scale[np.isfinite(run.scale)] for run in (ahead, behind)]
    return float(np.sqrt(np.mean([values[-1] ** 2 for values in learned if len(values)])))


def _smoothed_bias(ahead: PassRun, behind: PassRun, both: np.ndarray, variance_f: np.ndarray,
                   variance_b: np.ndarray) -> np.ndarray:
    """
    Return the gyro bias (N, 3) rad/s of both passes, combined by inverse variance.

    b = (V_b·b_f + V_f·b_b)/(V_f + V_b) with each pass's bias variance V (rad²/s²,
    :func:`_bias_variances`), what offlineVQF does with its bias covariances; ``behind`` is
    the backward pass in its own (reversed) order, whose bias is −b (it runs on −ω). The
    forward pass's alone where the backward pass has none.
    """
    reverse = slice(None, None, -1)
    forward = np.column_stack([ahead.bias, ahead.bias_yz])
    backward = -np.column_stack([behind.bias, behind.bias_yz])[reverse]
    total = variance_f + variance_b
    weight_b = np.where(both & (total > 0.0), variance_f / np.where(total > 0.0, total, 1.0),
                        np.where(both, 0.5, 0.0))[:, None]
    return forward + weight_b * np.where(both[:, None], backward - forward, 0.0)


def _bias_variances(tilts: tuple[np.ndarray, np.ndarray], counts: tuple[np.ndarray, np.ndarray],
                    rest_variances: tuple[np.ndarray, np.ndarray], accel_tilt: np.ndarray,
                    motion: np.ndarray, dt: np.ndarray, half_width: int,
                    p: KalmanParams) -> tuple[np.ndarray, np.ndarray]:
    """
    Return each pass's bias variance V (rad²/s²) in time order: what rests and motion told.

    Per pass (``tilts`` its angle, rad; ``counts`` its samples since its seed;
    ``rest_variances`` the kernel's P_b): motion tells the bias as the filter's
    growing-memory fit does, the slope of a line through n samples of the accelerometer's
    angle, variance 12·r'/(n(n² − 1)·dt³) with r' = ⟨(θ_a − θ)²⟩·dt (rad²·s) the
    accelerometer's residual power over the window (θ_a = ``accel_tilt``), plus what the
    pre-filter's seed leaves in it: the filter seeds f with one sample (error variance
    r'/dt) that decays as e^(−t/T_f), and a line fitted over T = n·dt s reads it as a slope
    of about 6·e₀·T_f/T², variance 36·T_f²·(r'/dt)/T⁴. n stops growing where the filter's
    growing-memory bias gain 6/(n(n + 1)dt) falls to its steady k₂·dt.
    No better than the gyro's scale error lets motion tell, m = σ_s²·⟨|ω|²⟩ (``motion``),
    and combined with the rests' P_b as information adds: 1/V = 1/P_b + 1/(fit + m).
    """
    r, _ = steady_state(p)
    k2 = math.sqrt(p.gyro_bias_walk ** 2 / r)
    steady = math.sqrt(6.0 / k2) / dt if k2 > 0.0 else np.inf
    lowpass = p.accel_lowpass_time
    out = []
    for tilt, count, rest in zip(tilts, counts, rest_variances):
        residual = np.nan_to_num(wrap_angle(accel_tilt - tilt))
        power = _window_mean(residual ** 2, np.ones(len(dt)), half_width) * dt   # rad²·s
        n = np.minimum(count, steady)
        span = n * dt                                                           # s
        fit = np.where(n >= 2.0, (12.0 * power / np.maximum(n * (n * n - 1.0) * dt ** 3, TINY)
                                  + 36.0 * lowpass ** 2 * (power / dt) / np.maximum(
                                      span ** 4, TINY)), np.inf)
        learned = fit + motion
        rest = np.nan_to_num(rest)
        told = np.isfinite(learned)
        learned = np.where(told, learned, 0.0)
        out.append(np.where(told, rest * learned / np.maximum(rest + learned, TINY), rest))
    return out[0], out[1]


def _motion_variance(rate: np.ndarray, half_width: int, p: KalmanParams) -> np.ndarray:
    """Return m = σ_s²·⟨|ω|²⟩ (rad²/s²): the bias error the gyro's scale error reads as."""
    return p.gyro_scale_error ** 2 * _window_mean(np.sum(rate ** 2, axis=1),
                                                  np.ones(len(rate)), half_width)


def zero_phase_tilt(rate: np.ndarray, accel: np.ndarray, dt: np.ndarray, restart: np.ndarray,
                    params: KalmanParams, missed: np.ndarray | None = None,
                    accel_var: np.ndarray | None = None) -> np.ndarray:
    """
    Return the tilt (rad) of the filter's accelerometer path run forward and backward.

    ``rate`` (N, 3) rad/s is the gyro less its bias, ``accel`` (N, 3) m/s² the specific
    force less its offsets, ``dt`` (N,) s the step into each sample, ``restart`` True where
    that step is not integrated (a seed, a gap: nothing is known across it). A clipped rate
    (Task 7) is integrated as read, as the causal filter does: ``missed`` (N,) rad² is the
    variance of the angle the step into each sample may have missed ((F·dt)² where the gyro
    clipped, plus what lost samples left unread,
    :func:`minseg_tilt.core.kalman_kernel.unread_turns`), ``accel_var`` (N,)
    rad² the variance of the accelerometer's direction at each sample, noise and
    disturbance; while missed angle is left (P_c, a Kalman update
    per sample) the pre-filter and the loop take at least the gain P_c/(P_c + accel_var),
    the causal filter's clip uncertainty, in each direction.

    In the frame the gyro propagates (every state vector turned by the step's
    rotation exp(−[ω·dt]×), as the filter turns its own), the specific force goes through
    the causal filter's accelerometer path H(s) = (k₁s + k₂)/((T_f·s + 1)(s² + k₁s + k₂))
    (the pre-filter T_f, then the angle-and-bias loop of gains k₁, k₂), and the result
    through the same path backward in time: zero phase, magnitude |H|². This is the
    structure of vqf's offlineVQF (the inertial-frame accelerometer low-passed forward and
    backward, the gyro integrated with the bias of both directions) with the project's own
    filter as the low pass.

    The ends of a stretch (between restarts) have data on one side only. A first backward
    run over the specific force (growing-memory gains after each restart, as the causal
    filter's after its seed) reaches each stretch's first sample with a full memory: the
    forward run starts there from that run's state instead of from one sample, and the
    final backward run starts at each stretch's last sample from the forward run's state.
    So both ends are carried by the run that arrives there with a full memory, and away
    from them the result is the forward-backward filtering alone.
    """
    r, k1 = steady_state(params)
    k2 = math.sqrt(params.gyro_bias_walk ** 2 / r)
    rate = np.ascontiguousarray(rate, dtype=float)
    accel = np.ascontiguousarray(accel, dtype=float)
    dt = np.ascontiguousarray(dt, dtype=float)
    restart = np.ascontiguousarray(restart, dtype=bool)
    missed = np.ascontiguousarray(np.zeros(len(dt)) if missed is None else missed, dtype=float)
    accel_var = np.ascontiguousarray(np.ones(len(dt)) if accel_var is None else accel_var,
                                     dtype=float)
    lowpass, scratch = params.accel_lowpass_time, np.zeros((3, 3))
    first_y, first_z = np.empty_like(accel), np.empty_like(accel)
    kernel.accel_path(rate, accel, dt, restart, missed, accel_var, k1, k2, lowpass, True, accel,
                      accel, False, first_y, first_z, scratch)
    ahead_y, ahead_z = np.empty_like(accel), np.empty_like(accel)
    kernel.accel_path(rate, accel, dt, restart, missed, accel_var, k1, k2, lowpass, False,
                      first_y, first_z, True, ahead_y, ahead_z, scratch)
    kernel.accel_path(rate, ahead_y, dt, restart, missed, accel_var, k1, k2, lowpass, True,
                      ahead_y, ahead_z, True, first_y, first_z, scratch)
    return np.arctan2(first_y[:, 1], first_y[:, 2])


def recording_clip_level(gyro: np.ndarray, params: KalmanParams) -> KalmanParams:
    """
    Return the parameters with the clipping level of the whole recording, gyro (N, 3) rad/s.

    With ``gyro_full_scale`` 0 the causal filter finds a clipping level as it goes, per side
    of each axis (:func:`minseg_tilt.core.kalman_kernel._clipped`): its largest reading so
    far read three times in a row, or its peak come back to in five flat runs within 0.5 %
    of it, each entered by a leap, above 125 °/s.
    So far is not the whole recording, and the time-reversed pass has a different past:
    three equal readings at the peak of its first seconds would clip a gyro that never
    clipped (BROAD 32). Both passes take the rule over the whole recording instead: a side
    clips just below its peak if the rule holds for it there (:func:`_side_clip_level`);
    the lowest such level is the full scale (one level for every side: the passes test
    |ω|), and without one the gyro never clips.
    """
    if params.gyro_full_scale > 0.0 or not params.gyro_clip_detection:
        return params
    levels = [level for axis in gyro.T for side in (axis, -axis)
              if (level := _side_clip_level(side)) > 0.0]
    full_scale = 0.0
    if levels:   # the kernel clips at full scale·SATURATION_FRACTION: not above the level
        full_scale = min(levels) / SATURATION_FRACTION
        while full_scale * SATURATION_FRACTION > min(levels):
            full_scale = math.nextafter(full_scale, 0.0)
        full_scale = min(full_scale, KALMAN_RANGES['gyro_full_scale'][1])
    return replace(params, gyro_full_scale=full_scale, gyro_clip_detection=False)


def _side_clip_level(reading: np.ndarray) -> float:
    """
    Return the clipping level (rad/s) of one side's readings (N,), or 0 if it never clips.

    The kernel's two rules over the whole recording: the largest reading read
    kernel.CLIP_RUN times in a row, or flat runs at the peak, the peak being the kernel's
    (the last reading that passed the peak before it by more than kernel.CLIP_TOLERANCE).
    """
    top = float(np.max(reading, initial=0.0))
    if top < kernel.MIN_FULL_SCALE:
        return 0.0

    def runs(flags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        edges = np.flatnonzero(np.diff(np.concatenate([[0], flags.astype(np.int8), [0]])))
        return edges[::2], edges[1::2] - edges[::2]
    if np.any(runs(reading == top)[1] >= kernel.CLIP_RUN):
        return top * (1.0 - kernel.CLIP_TOLERANCE)
    peak = kernel.ratchet_peak(reading)
    if peak < kernel.MIN_FULL_SCALE:
        return 0.0
    level = peak * (1.0 - kernel.CLIP_TOLERANCE)
    episodes = 0
    for start, length in zip(*runs(reading >= level)):
        if start == 0 or length < kernel.EPISODE_RUN:
            continue
        entry = reading[start] - reading[start - 1]
        within = np.max(np.abs(np.diff(reading[start:start + kernel.EPISODE_RUN])))
        episodes += entry > kernel.CLIP_STEEPNESS * within
    return level if episodes >= kernel.CLIP_EPISODES else 0.0


def _drift_variances(ahead: PassRun, behind: PassRun, rate: np.ndarray, both: np.ndarray,
                     half_width: int, p: KalmanParams) -> tuple[np.ndarray, np.ndarray]:
    """
    Return each pass's angle variance (rad²) from its bias errors, in time order.

    ``behind`` is the backward pass in its own (reversed) order, ``rate`` (N, 3) rad/s the
    gyro, ``both`` True where both passes estimate the sample. A pass's bias error δb drives
    its angle error through the loop by about δb/k₁. What it does not know of the bias has
    the shape P_b·m/(P_b + m): P_b (rest measurements, the kernel's own) combined with what
    motion tells, m = σ_s²·⟨|ω|²⟩ (the scale error the filter weighs its motion learning
    against). Its size is matched to the passes' bias disagreement Δb = b_b − b_f, of
    variance the sum of the two (they are independent). Added: the pre-filter's lag behind
    the up direction, T_f·(b_x − b_r,x), while the rest bias has not caught up.
    """
    _, k1 = steady_state(p)
    reverse = slice(None, None, -1)
    motion = _motion_variance(rate, half_width, p)
    bias_var_b = np.where(both, behind.bias_var[reverse], 0.0)
    shapes = []
    for bias_var in (ahead.bias_var, bias_var_b):
        total = bias_var + motion
        shapes.append(np.where(total > 0.0, bias_var * motion / np.maximum(total, TINY), 0.0))
    # the backward pass runs on −ω: its bias is −b
    gap = np.where(both, -behind.bias[reverse] - ahead.bias, 0.0)
    spread = np.where(both, shapes[0] + shapes[1], 0.0)
    size = _window_mean(gap ** 2, spread, half_width)
    size = np.where(_window_mean(spread, np.ones(len(rate)), half_width) > 0.0, size, 0.0)
    # the pre-filter turns with ω − b_r: it lags the up direction by T_f·(b − b_r)
    lags = (ahead.bias - ahead.rest_bias, behind.bias[reverse] - behind.rest_bias[reverse])
    return tuple(size * shape / (k1 * k1) + np.nan_to_num(p.accel_lowpass_time * lag) ** 2
                 for shape, lag in zip(shapes, lags))


def _usable(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
            p: KalmanParams) -> np.ndarray:
    """
    Return the indices of the samples the causal filter reads (README: bad samples).

    Finite stamp and readings, and not an all-zero specific force (less the offsets); which
    of them it integrates or restarts on is for its step rules (:func:`run_pass`).
    """
    a = accel - np.array([0.0, p.accel_bias_y, p.accel_bias_z])
    finite = finite_samples(t, gyro, accel)
    return np.flatnonzero(finite & np.any(a != 0.0, axis=1))


def _stretches(t: np.ndarray, p: KalmanParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return (seed, last, dt) of the kept stamps t (s).

    ``seed`` is True where the forward pass is seeded, ``last`` on the last sample of each
    gapless stretch, ``dt`` each sample's step (s; the median step on a seed; 1 s for the
    one sample of a recording without ``sample_time``, whose σ :func:`smooth` leaves NaN).
    """
    if p.sample_time > 0.0:
        dt = np.full(len(t), p.sample_time)
        seed = np.zeros(len(t), dtype=bool)
    else:
        dt = np.diff(t, prepend=t[0])
        seed = dt > p.max_gap           # the forward pass restarted after a gap here
        dt = np.where(seed, np.median(dt[1:]) if len(dt) > 1 else 1.0, dt)
        dt[0] = dt[1] if len(dt) > 1 else 1.0
    seed[0] = True
    return seed, np.append(seed[1:], True), dt


def _step_rates(rate: np.ndarray, last: np.ndarray) -> np.ndarray:
    """Return the rate (rad/s) of the step from kept sample k + 1 back to k: ω(k + 1)."""
    return np.where(last[:, None], rate, np.roll(rate, -1, axis=0))


def _bridge(tilt: np.ndarray, variance: np.ndarray, clipped: np.ndarray, stretch: np.ndarray,
            clock: np.ndarray, rate: np.ndarray, dt: np.ndarray, p: KalmanParams) -> None:
    """
    Replace the samples of a clipped run by the Brownian bridge between its ends.

    Inside a run of clipped rates (the steps into samples k and k + 1 both clipped) neither
    pass knows the rotation: the true rate is the one read, ``rate`` (rad/s, x, less the
    bias), plus an excess that is a random walk of variance F²·dt per step (F the full
    scale, the filter's own model of a clipped step). Tied to the smoothed angles just
    before the run (θ₀, P₀) and just after it (θ₁, P₁), its conditional mean is the angle
    the read rate turns, G(τ), plus the linear interpolation of what it missed,
    θ₀ + G(τ) + λ·Δ, λ = τ/T, Δ = wrap(θ₁ − θ₀ − G(T)) (so a clipped turn past 180° keeps
    the direction the gyro read), its variance (1 − λ)²·P₀ + λ²·P₁ + F²·dt·τ(T − τ)/T.
    A run at the start or the end of a stretch (``stretch`` numbers the gapless ones; a
    bridge never spans a gap) has one end only, its own first or last sample being no more
    than one accelerometer reading: there the angle is carried from that one end by the
    read rate, the variance growing by F²·dt per step. The arrays are modified in place.
    """
    same_next = np.append(stretch[1:] == stretch[:-1], False)
    same_previous = np.insert(stretch[1:] == stretch[:-1], 0, False)
    inside = clipped & ((np.append(clipped[1:], False) & same_next) | ~same_next
                        | ~same_previous)
    if not inside.any():
        return
    n = len(tilt)
    index = np.arange(n)
    before = np.maximum.accumulate(np.where(inside, -1, index))
    after = np.minimum.accumulate(np.where(inside, n, index)[::-1])[::-1]
    k = np.flatnonzero(inside)
    a, b = before[k], after[k]
    has_a = (a >= 0) & (stretch[np.maximum(a, 0)] == stretch[k])
    has_b = (b < n) & (stretch[np.minimum(b, n - 1)] == stretch[k])
    a, b = np.maximum(a, 0), np.minimum(b, n - 1)
    turned = np.cumsum(rate * dt)        # rad; the step into sample j turns rate(j)·dt(j)
    step = float(np.median(dt))
    rate_variance = p.gyro_full_scale ** 2 * step       # rad²/s
    new_tilt, new_variance = tilt[k].copy(), variance[k].copy()
    both = has_a & has_b
    ka, kb, kk = a[both], b[both], k[both]
    span = clock[kb] - clock[ka]
    lam = (clock[kk] - clock[ka]) / span
    missed = wrap_angle(tilt[kb] - tilt[ka] - (turned[kb] - turned[ka]))
    new_tilt[both] = tilt[ka] + (turned[kk] - turned[ka]) + lam * missed
    new_variance[both] = ((1.0 - lam) ** 2 * variance[ka] + lam ** 2 * variance[kb]
                          + rate_variance * (clock[kk] - clock[ka]) * (clock[kb] - clock[kk])
                          / span)
    ahead = has_a & ~has_b
    ka, kk = a[ahead], k[ahead]
    new_tilt[ahead] = tilt[ka] + (turned[kk] - turned[ka])
    new_variance[ahead] = variance[ka] + rate_variance * (clock[kk] - clock[ka])
    behind = has_b & ~has_a
    kb, kk = b[behind], k[behind]
    new_tilt[behind] = tilt[kb] - (turned[kb] - turned[kk])
    new_variance[behind] = variance[kb] + rate_variance * (clock[kb] - clock[kk])
    tilt[k] = wrap_angle(new_tilt)
    variance[k] = new_variance


def _clipped(gyro: np.ndarray, p: KalmanParams) -> np.ndarray:
    """Return True where a gyro axis reads at its full scale (Task 7), as the filter tests."""
    if p.gyro_full_scale <= 0.0:
        return np.zeros(len(gyro), dtype=bool)
    return np.any(np.abs(gyro) >= p.gyro_full_scale * SATURATION_FRACTION, axis=1)


def within_two_sigma(smoothed: Smoothed, truth: np.ndarray, mask: np.ndarray) -> float:
    """Return the fraction of the samples in ``mask`` whose error lies within ±2σ (NaN if none)."""
    error = np.abs(wrap_angle(smoothed.tilt - truth))
    use = mask & np.isfinite(error) & np.isfinite(smoothed.std)
    if not use.any():
        return math.nan
    return float(np.mean(error[use] <= 2.0 * smoothed.std[use]))
