"""
The tilt Kalman filter's per-sample recursion in plain scalar arithmetic.

One function, :func:`step`, advances the whole filter state by one sample; :func:`run`
loops it over arrays. Both are compiled by numba when it is installed
(:mod:`minseg_tilt.core.compiled`), so the per-sample ``TiltKalman.update`` and the batch
run the very same machine code and agree to the last bit; without numba they run as plain
Python with the same numbers. The equations are documented in
:mod:`minseg_tilt.core.kalman`; the code here only keeps them in floats, without numpy on
3-vectors (a numpy call on a 3-vector costs about a microsecond, the arithmetic nanoseconds).

The state ``x`` (float64 array or list, :data:`STATE_SIZE`) and the coefficients ``c``
(:func:`minseg_tilt.core.kalman.coefficients`, :data:`COEFFICIENT_SIZE`) are flat so that a
compiled call takes them without conversion.

The offline smoother's compiled loops over the same rules live here too (:func:`accel_path`,
:func:`unread_turns`, :func:`ratchet_peak`, :func:`run_figures`): numba's cache of a compiled
caller is not refreshed when a function it calls from another file changes.
"""

import math

from minseg_tilt.core.compiled import njit

# state x: indices
U = 0            # u (3): up direction in the sensor frame, in g
B = 3            # b (3): gyro bias, rad/s
F = 6            # f (3): the accelerometer pre-filter, in g
V = 9            # ū (3): the bias-free reference up direction, in g
REST_BIAS = 12   # b_r (3): the rest bias, rad/s
REST_LOW = 15    # l (6): the rest detector's low pass of ω (rad/s) and a (m/s²)
POWER = 21       # s: the disturbance power, m²/s⁴
COUNT = 22       # n: samples since the seed
CLOCK = 23       # s since the first sample (integrated steps only)
LAST_MOTION = 24  # s, the clock at the last sample that was not still
REST_COUNT = 25  # rest samples seen so far
# what depends on dt alone, kept for the next samples of the same dt to 1e-9 (the usual case)
CACHE_DT = 26       # s, the dt they were computed for (0 = none)
BETA_POWER = 27     # exp(−dt/T_w)
BETA_REST = 28      # exp(−dt/T_l)
REST_FLOOR = 29     # 1 − exp(−dt·K_b/N_g)
K_LOWPASS = 30      # 1 − exp(−dt/T_f)
STEADY_ANGLE = 31   # steady-state g₁, undisturbed and unsaturated
STEADY_BIAS = 32    # steady-state g₂
STEADY_REF = 33     # steady-state k_ref
BIAS_VAR = 34       # P_b, rad²/s²: the variance of the bias as measured at rest, aged
CLIP_VAR = 35       # P_c, rad²: the angle not known since the gyro clipped or samples were lost
# the clip detector, per side of each axis (SIDES: +x, −x, +y, −y, +z, −z)
PEAK = 36           # (6) rad/s, each side's peak: the first reading past the last by 0.5 %
PEAK_TOP = 42       # (6) rad/s, the largest reading seen on each side
PEAK_RUN = 48       # (6) readings in a row within CLIP_TOLERANCE of the peak
PEAK_SAME = 54      # (6) readings in a row that repeat the largest reading exactly
PEAK_EPISODES = 60  # (6) flat runs at the peak (EPISODE_RUN readings, entered steeply)
PEAK_ENTRY = 66     # (6) rad/s, the step into the current run
PEAK_STEP = 72      # (6) rad/s, the largest step within it
CLIP_LEVEL = 78     # (6) rad/s, the clipping level found on each side (0 = none yet)
# the expansion point of the cache: dt_c (s) and exp(−a·dt_c) of each rate a (1/s) below
CENTER = 84         # s, 0 = none (the tuning changed)
CENTER_EXP = 85     # (5) exp(−a·dt_c) for RATES, in their order
CENTER_EXPM1 = 90   # (5) 1 − exp(−a·dt_c)
RATES = 95          # (5) 1/T_w, 1/T_l, K_b/N_g, 1/T_f, k₁ (1/s)
MAX_RATE = 100      # the largest of them, 1/s
K2 = 101            # k₂ = √(q_b/r), 1/s²
SCALE = 102         # m: the learned gyro scale-factor error: the rate is (1 + m)·(ω − b_r)
J_U = 103           # (3) ∂u/∂m, in g
J_F = 106           # (3) ∂f/∂m, in g
SCALE_VAR = 109     # P_m: what is not known of m (its variance)
# (6 × 2) per side, m and P_m before its first flat run at a peak ≥ 125 °/s: a clip found
# there undoes what the readings that revealed it, taken as read, taught m
SCALE_SAVED = 110
LAST_RATE = 122     # (3) rad/s, the rate read at the previous sample
NOMINAL_STEP = 125  # s, the stream's usual step, a running median of dt (0 = none yet)
SAVED_AT = 126      # (6) s, the clock when each side's m was saved
FLAT_RUNS = 132     # (6) flat runs each side has had since then, at any peak ≥ 125 °/s
# the drift check (:func:`_drift`): two axes of the gyro-propagated frame in the sensor
# frame, and the pre-filter's direction in that frame at the last DRIFT_LAG_LONG + 1 blocks
DRIFT_AXES = 138    # (6) e_1, e_2: the frame's axes, turned as u is (e_3 = e_1 × e_2)
DRIFT_START = 144   # s, the clock at this block's start
DRIFT_BLOCKS = 145  # blocks completed since the seed
DRIFT_SHORT = 146   # rad², the mean squared turn between blocks DRIFT_LAG_SHORT apart
DRIFT_LONG = 147    # rad², the same DRIFT_LAG_LONG apart
DRIFT_PAIRS = 148   # (2) pairs in each mean (its memory: at most DRIFT_MEMORY)
DRIFT_FACTOR = 150  # the factor on N_g the gains use now (1 until the check finds a drift)
DRIFT_RING = 151    # (3·(DRIFT_LAG_LONG + 1)) block directions, a ring (STATE_SIZE below)
# the accelerometer's per-axis gains (:func:`_accel_gains`): a is read as (1 + δ)·a
GAIN = 250          # (3) δ
GAIN_VAR = 253      # (9) P_δ, 3 × 3, row-major
GAIN_SUM = 262      # (9) the block's Σ A·e_i·r_i (r = a/g as read): three columns
GAIN_NORM = 271     # (2) the block's Σ|m| and Σ|m|² (m = (1 + δ)·r)
GAIN_COUNT = 273    # samples in the block
GAIN_START = 274    # s, the clock at the block's start
GAIN_VALID = 275    # 1 while no clipped sample or seed has spoiled the block
# a dt within this of dt_c, in units of the largest rate's time, is expanded about dt_c
# (the third-order series of exp is exact in double there) instead of recomputed: stamps
# that jitter (a device clock read in µs) then cost no exponential per sample
EXPANSION_RANGE = 1e-4

# A gyro clips at its full scale: it then reads the same extreme value sample after sample,
# exactly where it puts out its raw counts (the MPU-6050), within a fraction of a percent
# where it puts out calibrated rates, into which the calibration mixes the other axes and
# the temperature (RepoIMU's T-stick: within 0.4 % of the level, and 7.26 rad/s on one side
# against 7.37 on the other, so each side of an axis has a level of its own). A side's
# clipping level is found from the data, above the smallest full scale MEMS gyros have
# (±125 °/s), when its largest reading is read CLIP_RUN times in a row exactly, or when its
# peak (the first reading past the one before by more than CLIP_TOLERANCE: a peak that
# creeps up starts the count afresh) is come back to in CLIP_EPISODES flat runs:
# EPISODE_RUN readings or more within CLIP_TOLERANCE of it, entered by a step more than
# CLIP_STEEPNESS times the largest step among them (a run at a seed was not seen entered).
# A clip is entered by a leap and then stays flat; the rounded top of a smooth peak,
# sampled anywhere, is entered by at most three times its steps within (a parabola), so a
# swing that comes back to one peak rate again and again is no clip. (No false level on
# any BROAD or Song trial, up to 18 rad/s at 286 Hz.) The level is CLIP_TOLERANCE below
# the peak it was found at; readings from there on count as clipped.
CLIP_RUN = 3
CLIP_TOLERANCE = 5e-3   # fraction of the peak
EPISODE_RUN = 3         # readings
CLIP_STEEPNESS = 4.0    # entry step / largest step within
CLIP_EPISODES = 5       # flat runs
SIDES = 6
MIN_FULL_SCALE = 2.18   # rad/s = 125 °/s
# The learned scale m stays within 3 σ_s (the gyro's tolerance and the accelerometer's,
# which m is measured against, together): a run of readings it mistakes for a scale error
# (a clip too short to be recognised) cannot turn the gyro further than that; and never
# beyond ±50 %, however wide σ_s (a gyro that reads half or 1.5 times the rate, or the
# wrong way, is misconfigured: 1 + m stays positive)
SCALE_BOUND = 3.0
MAX_SCALE = 0.5

# A step more than LOST_STEP usual steps long lost samples (stamps that jitter, or are
# rounded to the millisecond, make steps of 0.8–1.2 of the usual one; a lost sample makes
# one of about 2). The usual step is a running median of dt: it moves by this fraction of
# itself a sample towards each new dt (about 70 samples to take a rate twice or half the
# old one; started afresh on a seed and on a retune)
LOST_STEP = 1.5
NOMINAL_STEP_RATE = 1e-2

# The drift check. The gyro's datasheet noise density is what it shows at rest; in motion
# its scale, cross-axis and integration errors can make the gyro-propagated frame wander
# from gravity much faster (a hand-held slow rotation, BROAD 01: 90 times the density's
# random walk). The filter measures that wander: the pre-filter f (the accelerometer
# low-passed over T_f in that frame), taken at the end of each block of DRIFT_BLOCK and
# expressed in the gyro-propagated frame, moves between blocks
# DRIFT_LAG_SHORT and DRIFT_LAG_LONG apart by mean squares D_s and D_l. A disturbance that
# comes and goes (a push, a translation, vibration) moves it as much at either lag
# (D_l/D_s ≈ 1); a drift of the frame moves it in proportion to the lag or faster
# (D_l/D_s = 4 for a random walk, 16 for a rate error). Where D_l > DRIFT_RATIO·D_s, the
# drift outweighs the disturbance at the short lag and the gains take the gyro noise
# density times drift_noise_factor; below, the datasheet's. It decides only once the long
# lag has been seen over a span of its own length (DRIFT_LAG_LONG pairs: the first pairs of
# a motion that starts from a rest compare rest with motion at the long lag and mostly rest
# with rest at the short one). The means run over at most DRIFT_MEMORY pairs (then forget
# with that memory); a seed restarts the blocks, not the means.
DRIFT_BLOCK = 1.0       # s
DRIFT_LAG_SHORT = 8     # blocks
DRIFT_LAG_LONG = 32     # blocks
DRIFT_RATIO = 3.0
DRIFT_MEMORY = 300.0    # pairs
STATE_SIZE = GAIN_VALID + 1
assert DRIFT_RING + 3 * (DRIFT_LAG_LONG + 1) <= GAIN   # the drift ring ends before the gains

# The accelerometer's gains (:func:`_accel_gains`) are learned a block of GAIN_BLOCK at a
# time. The block must be long against the body's own velocity changes, whose average
# over it, Δv/(g·T), adds (Δv/(g·T))² to |F|² (hand-held BROAD trials: the block's mean
# of 1 − |F|² is 0.005 more negative at 1 s than at 4 s), and short against the
# orientation's changes, which are what tell the axes apart (the Song rig reverses every
# 3.9 s: over 4 s blocks the columns G hardly differ from block to block).
GAIN_BLOCK = 2.0   # s

# coefficients c: indices
GYRO_NOISE = 0        # N_g, rad/s/√Hz
BIAS_WALK = 1         # K_b, rad/s/√s
ACCEL_NOISE = 2       # N_a, m/s²/√Hz
LOWPASS_TIME = 3      # T_f, s (0 = no pre-filter)
REST_GYRO = 4         # ω_r, rad/s
REST_ACCEL = 5        # a_r, m/s²
REST_TIME = 6         # T_r, s
REST_FILTER = 7       # T_l, s
DISTURBANCE_TIME = 8  # T_d, s
WINDOW = 9            # T_w, s (> 0)
SATURATION = 10       # rad/s: a gyro axis at or above it is clipped (0 = never)
GRAVITY = 11          # g, m/s²
ACCEL_BIAS_Y = 12     # m/s²
ACCEL_BIAS_Z = 13     # m/s²
SCALE_ERROR = 14      # σ_s: the gyro's scale-factor and cross-axis error (fraction)
CLIP_DETECTION = 15   # 1 = find the clipping level from the data when SATURATION is 0
FOLLOW_TIME = 16      # s: before any rest, b_r,x follows the learned b_x with it (0 = never)
SCALE_CORRELATION = 17   # τ_c, s: the disturbance's correlation time in m's update; 0 = off
DRIFT_NOISE_FACTOR = 18  # the factor on N_g where the drift check finds a drift (1 = off)
GAIN_ERROR = 19       # σ_a: the accelerometer's per-axis gain tolerance (fraction); 0 = off
COEFFICIENT_SIZE = 20


@njit
def steady_gains(dt: float, q_g: float, r: float, q_b: float) -> tuple[float, float, float]:
    """
    Return the steady-state (g₁, g₂, k_ref) for dt (s), q_g (rad²/s), r (rad²·s), q_b (rad²/s³).

    k₁ = √(q_g/r + 2√(q_b/r)), k₂ = √(q_b/r); g₁ = 1 − exp(−k₁·dt), g₂ = k₂·dt; k_ref is the
    exact discrete steady state of θ(k) = θ(k−1) + w, z = θ + v (the reference stage).
    """
    q = q_g * dt
    r_k = r / dt
    prior = 0.5 * (q + math.sqrt(q * q + 4.0 * q * r_k))
    k2 = math.sqrt(q_b / r)
    k1 = math.sqrt(q_g / r + 2.0 * k2)
    return -math.expm1(-k1 * dt), k2 * dt, prior / (prior + r_k)


@njit
def gains(dt: float, power: float, saturated: bool, count: float, factor: float,
          c) -> tuple[float, float, float]:
    """
    Return (g₁, g₂, k_ref) for a step dt (s), disturbance power s (m²/s⁴), sample count n.

    ``factor`` multiplies the gyro noise density (the drift check's, :func:`_drift`).

    g₁ (no unit) and g₂ (1/s) are the gains of the angle and the bias, k_ref (no unit) the
    gain of the bias-free reference stage (:func:`steady_gains`). Until the steady state
    takes over, the growing-memory gains of a constant angle and bias, 2(2n − 1)/(n(n + 1))
    and 6/(n(n + 1)·dt), are used (:func:`memory_gains`), weighted down by the same
    disturbance factor as the accelerometer noise. A saturated sample gets no bias gain.
    """
    if dt <= 0.0:
        dt = 1.0   # a seeding sample (dt = 0) uses no gain
    noise = c[ACCEL_NOISE] * c[ACCEL_NOISE]
    # the accelerometer's own noise in (|a| − g)² (per-sample variance N_a²/dt) is no motion
    disturbance = c[DISTURBANCE_TIME] * max(power - noise / dt, 0.0)
    r = (noise + disturbance) / (c[GRAVITY] * c[GRAVITY])           # rad²·s
    q_g = (c[GYRO_NOISE] * factor) ** 2                               # rad²/s
    angle, bias, reference = steady_gains(dt, q_g, r, c[BIAS_WALK] * c[BIAS_WALK])
    bias = min(bias, bias_gain_bound(angle, dt))
    return memory_gains(angle, bias, reference, noise / (noise + disturbance), count, dt,
                        saturated)


@njit
def memory_gains(angle: float, bias: float, reference: float, weight: float, count: float,
                 dt: float, saturated: bool) -> tuple[float, float, float]:
    """
    Return the steady gains raised to the growing-memory ones of n = count samples.

    ``bias``, the steady g₂, is already within :func:`bias_gain_bound` of the steady g₁.
    """
    n = max(count, 1.0)
    memory = n * (n + 1.0)
    angle = min(max(angle, weight * 2.0 * (2.0 * n - 1.0) / memory), 1.0)
    bias = 0.0 if saturated else max(bias, weight * 6.0 / (memory * dt))
    return angle, bias, max(reference, weight / n)


@njit
def bias_gain_bound(angle: float, dt: float) -> float:
    """
    Return the largest steady bias gain g₂ (1/s) for the angle gain g₁ = angle and step dt (s).

    g₂·dt = 2(2 − g₁) − 4√(1 − g₁), the bias gain a discrete steady-state filter pairs with
    g₁ (Kalata 1984): about k₁²dt²/2, above k₂·dt² (equal without gyro noise), so it binds
    only at long steps (from about 2 s with the defaults), where k₂·dt alone breaks the
    angle-and-bias loop (beyond about 6.6 s). The growing-memory gains are stable as they are.
    """
    return (2.0 * (2.0 - angle) - 4.0 * math.sqrt(1.0 - angle)) / dt


@njit
def rodrigues(px: float, py: float, pz: float) -> tuple[float, float, float]:
    """
    Return (s, k, κ) of the rotation A = exp([p]×) = κ·I + s·[p]× + k·p·pᵀ, p in rad.

    s = sin θ/θ, k = (1 − cos θ)/θ², κ = 1 − k·θ² = cos θ, θ = |p|; below 0.01 rad their
    series to θ⁶, exact in double there.
    """
    theta2 = px * px + py * py + pz * pz
    if theta2 < 1e-4:
        s = 1.0 - theta2 / 6.0 * (1.0 - theta2 / 20.0 * (1.0 - theta2 / 42.0))
        k = 0.5 * (1.0 - theta2 / 12.0 * (1.0 - theta2 / 30.0 * (1.0 - theta2 / 56.0)))
    else:
        theta = math.sqrt(theta2)
        s = math.sin(theta) / theta
        k = (1.0 - math.cos(theta)) / theta2
    return s, k, 1.0 - k * theta2


@njit
def turned(px: float, py: float, pz: float, s: float, k: float, kappa: float,
           wx: float, wy: float, wz: float) -> tuple[float, float, float]:
    """Return A·w for A = exp([p]×) (:func:`rodrigues`): κ·w + s·(p × w) + k·(p·w)·p."""
    dot = k * (px * wx + py * wy + pz * wz)
    return (kappa * wx + s * (py * wz - pz * wy) + dot * px,
            kappa * wy + s * (pz * wx - px * wz) + dot * py,
            kappa * wz + s * (px * wy - py * wx) + dot * pz)


@njit
def step(x, c, ok: bool, dt: float, gx: float, gy: float, gz: float,
         ax: float, ay: float, az: float) -> float:
    """
    Advance the state x by one sample and return the tilt θ = atan2(u_y, u_z) (rad).

    ``ok`` is True on an integrated step of dt (s), False on a seed (the first sample, or the
    first after a gap: dt is then 0); gyro in rad/s, accel in m/s², sensor frame.
    """
    g = c[GRAVITY]
    ay -= c[ACCEL_BIAS_Y]
    az -= c[ACCEL_BIAS_Z]
    learning_gains = c[GAIN_ERROR] > 0.0
    read_x, read_y, read_z = ax / g, ay / g, az / g   # as read, in g
    if learning_gains:
        ax *= 1.0 + x[GAIN]
        ay *= 1.0 + x[GAIN + 1]
        az *= 1.0 + x[GAIN + 2]
    # measurement: the specific force in g, and | |a| − g |² (m²/s⁴)
    mx, my, mz = ax / g, ay / g, az / g
    excess = math.sqrt(ax * ax + ay * ay + az * az) - g
    if ok and abs(dt - x[CACHE_DT]) > 1e-9 * dt:   # stamps jitter by a few ulp
        _cache(x, c, dt)
    beta = x[BETA_POWER] if ok else 0.0
    power = beta * x[POWER] + (1.0 - beta) * excess * excess
    x[POWER] = power
    count = x[COUNT] + 1.0 if ok else 1.0
    x[COUNT] = count

    # rest detection: the low pass l of (ω, a), still while both stay near it
    beta = x[BETA_REST] if ok else 0.0
    keep = 1.0 - beta
    lgx = beta * x[REST_LOW] + keep * gx
    lgy = beta * x[REST_LOW + 1] + keep * gy
    lgz = beta * x[REST_LOW + 2] + keep * gz
    lax = beta * x[REST_LOW + 3] + keep * ax
    lay = beta * x[REST_LOW + 4] + keep * ay
    laz = beta * x[REST_LOW + 5] + keep * az
    x[REST_LOW], x[REST_LOW + 1], x[REST_LOW + 2] = lgx, lgy, lgz
    x[REST_LOW + 3], x[REST_LOW + 4], x[REST_LOW + 5] = lax, lay, laz
    w_r = c[REST_GYRO]
    still = (ok
             and (gx - lgx) ** 2 + (gy - lgy) ** 2 + (gz - lgz) ** 2 < w_r * w_r
             and ((ax - lax) ** 2 + (ay - lay) ** 2 + (az - laz) ** 2
                  < c[REST_ACCEL] * c[REST_ACCEL])
             and abs(lgx) < w_r and abs(lgy) < w_r and abs(lgz) < w_r)
    clock = x[CLOCK] + dt
    x[CLOCK] = clock
    if not still:
        x[LAST_MOTION] = clock
    rest_gain = 0.0
    bias_var = x[BIAS_VAR] + c[BIAS_WALK] * c[BIAS_WALK] * dt
    if still and clock - x[LAST_MOTION] >= c[REST_TIME]:
        x[REST_COUNT] += 1.0
        rest_gain = max(x[REST_FLOOR], 1.0 / x[REST_COUNT])
        # a rest sample measures the bias with the gyro's per-sample noise N_g²/dt
        noise = c[GYRO_NOISE] * c[GYRO_NOISE] / dt
        if bias_var + noise > 0.0:
            bias_var = bias_var * noise / (bias_var + noise)
    x[BIAS_VAR] = bias_var
    rbx = (1.0 - rest_gain) * x[REST_BIAS] + rest_gain * lgx
    rby = (1.0 - rest_gain) * x[REST_BIAS + 1] + rest_gain * lgy
    rbz = (1.0 - rest_gain) * x[REST_BIAS + 2] + rest_gain * lgz
    if ok and x[REST_COUNT] == 0.0 and c[FOLLOW_TIME] > 0.0:
        # never at rest: b_r,x follows the learned x bias slowly, so that the pre-filter
        # does not lag the tilt by T_f·b_x forever (the Song trials never rest). Only x:
        # for motion about x a y or z bias turns u out of the tilt plane, which the tilt
        # feels only to second order (to first in sin(pitch) when pitched), and a
        # pre-filter that turns with the learned y and z biases closes their loop through
        # it: on a 20 min sweep about x they ran off (Song roll_slow: b_z 27 °/s, 9° RMS
        # in its last minutes)
        k_b = dt / (c[FOLLOW_TIME] + dt)
        rbx += k_b * (x[B] - rbx)
    x[REST_BIAS], x[REST_BIAS + 1], x[REST_BIAS + 2] = rbx, rby, rbz

    saturation = c[SATURATION]
    if saturation > 0.0:
        saturated = abs(gx) >= saturation or abs(gy) >= saturation or abs(gz) >= saturation
        level = saturation
    elif c[CLIP_DETECTION] > 0.0:
        lx, ly, lz = x[LAST_RATE], x[LAST_RATE + 1], x[LAST_RATE + 2]
        saturated = (_clipped(x, 0, gx, lx, ok) | _clipped(x, 1, -gx, -lx, ok)
                     | _clipped(x, 2, gy, ly, ok) | _clipped(x, 3, -gy, -ly, ok)
                     | _clipped(x, 4, gz, lz, ok) | _clipped(x, 5, -gz, -lz, ok))
        level = x[CLIP_LEVEL]
        for side in range(1, SIDES):
            level = max(level, x[CLIP_LEVEL + side])
    else:
        saturated = False
        level = 0.0
    if ok and c[DISTURBANCE_TIME] == 0.0:   # the steady gains are cached
        angle_gain, bias_gain, reference_gain = memory_gains(
            x[STEADY_ANGLE], x[STEADY_BIAS], x[STEADY_REF], 1.0, count, dt, saturated)
    else:
        angle_gain, bias_gain, reference_gain = gains(dt, power, saturated, count,
                                                      x[DRIFT_FACTOR], c)

    # A_r = exp(−[(ω − b_r)·dt]×) (Rodrigues): A·w = κ·w + s·(φ × w) + k·(φ·w)·φ
    if ok:
        # the turn (ω − b_r)·dt as read (rad), and A_r of it times the learned scale (1 + m)
        wx, wy, wz = (gx - rbx) * dt, (gy - rby) * dt, (gz - rbz) * dt
        factor = 1.0 + x[SCALE]
        px, py, pz = -factor * wx, -factor * wy, -factor * wz
        s, k, kappa = rodrigues(px, py, pz)
    else:
        px = py = pz = s = k = kappa = 0.0   # a seed: A = 0, nothing is propagated
        wx = wy = wz = 0.0

    # a clipped rate (Task 7) is a lower bound: it is integrated as read, and the angle it
    # missed, of the order of the full scale times the step, is not known until the
    # accelerometer tells it (P_c, with the accelerometer's noise and the disturbance power)
    clip_var = x[CLIP_VAR] if ok else 0.0   # a seed knows nothing of the turn before it
    if saturated:
        clip_var += (level * dt) ** 2
    # a step that lost samples integrates the rate read at its end over the whole of it:
    # over the part not sampled, Δ = dt − dt_n, a rate that changed by Δω across the step
    # errs by up to |Δω|·Δ/2 (linear in between); that angle is not known either
    # (the Song logger's 15–44 ms gaps in 150–450 °/s sweeps)
    if ok:
        change = ((gx - x[LAST_RATE]) ** 2 + (gy - x[LAST_RATE + 1]) ** 2
                  + (gz - x[LAST_RATE + 2]) ** 2)
        unread, x[NOMINAL_STEP] = unread_turn(x[NOMINAL_STEP], dt, change)
        clip_var += unread
    else:
        x[NOMINAL_STEP] = 0.0   # a seed: the stream may come back at another rate
    x[LAST_RATE], x[LAST_RATE + 1], x[LAST_RATE + 2] = gx, gy, gz
    clip_gain = 0.0
    if clip_var > 0.0:
        accel_var = (c[ACCEL_NOISE] * c[ACCEL_NOISE] / max(dt, 1e-9) + power) / (g * g)
        clip_gain = clip_var / (clip_var + accel_var)
        clip_var *= 1.0 - clip_gain
        if clip_var < 1e-12:
            clip_var = 0.0
    x[CLIP_VAR] = clip_var
    # the pre-filter f = (1 − k_f)·A_r·f + k_f·a/g
    if c[LOWPASS_TIME] <= 0.0:
        fx, fy, fz = mx, my, mz
        jfx = jfy = jfz = 0.0
    else:
        k_f = max(x[K_LOWPASS], clip_gain) if ok else 1.0
        tx, ty, tz = turned(px, py, pz, s, k, kappa, x[F], x[F + 1], x[F + 2])
        fx = (1.0 - k_f) * tx + k_f * mx
        fy = (1.0 - k_f) * ty + k_f * my
        fz = (1.0 - k_f) * tz + k_f * mz
        # ∂f/∂m = (1 − k_f)·(A_r·∂f/∂m − w × A_r·f), w the turn as read
        qx, qy, qz = turned(px, py, pz, s, k, kappa, x[J_F], x[J_F + 1], x[J_F + 2])
        jfx = (1.0 - k_f) * (qx - (wy * tz - wz * ty))
        jfy = (1.0 - k_f) * (qy - (wz * tx - wx * tz))
        jfz = (1.0 - k_f) * (qz - (wx * ty - wy * tx))
    x[F], x[F + 1], x[F + 2] = fx, fy, fz
    x[J_F], x[J_F + 1], x[J_F + 2] = jfx, jfy, jfz

    # the bias-free reference ū = (1 − k_ref)·A_r·ū + k_ref·f
    k_ref = reference_gain if ok else 1.0
    tx, ty, tz = turned(px, py, pz, s, k, kappa, x[V], x[V + 1], x[V + 2])
    vx = (1.0 - k_ref) * tx + k_ref * fx
    vy = (1.0 - k_ref) * ty + k_ref * fy
    vz = (1.0 - k_ref) * tz + k_ref * fz
    x[V], x[V + 1], x[V + 2] = vx, vy, vz
    norm = math.sqrt(vx * vx + vy * vy + vz * vz)
    rx, ry, rz = vx / norm, vy / norm, vz / norm

    # propagation u⁻ = A_r·u + dt·((b − b_r) × ū), correction with e = f − u⁻
    g1 = max(angle_gain, clip_gain) if ok else 1.0
    g2 = bias_gain if ok else 0.0
    # bias observability from motion: the gyro's scale error at the rate turned, σ_s·|ω|,
    # reads like a bias; the accelerometer tells the bias only where that error is small
    # against what is not known of the bias (P_b): weight P_b / (P_b + σ_s²·|ω − b_r|²)
    scale = c[SCALE_ERROR] * c[SCALE_ERROR] * ((gx - rbx) ** 2 + (gy - rby) ** 2
                                               + (gz - rbz) ** 2)
    if scale > 0.0:
        g2 *= bias_var / (bias_var + scale)
    bx, by, bz = x[B], x[B + 1], x[B + 2]
    tx, ty, tz = turned(px, py, pz, s, k, kappa, x[U], x[U + 1], x[U + 2])
    dx, dy, dz = (bx - rbx) * dt, (by - rby) * dt, (bz - rbz) * dt
    ux_ = tx + (dy * rz - dz * ry)
    uy_ = ty + (dz * rx - dx * rz)
    uz_ = tz + (dx * ry - dy * rx)
    ex, ey, ez = fx - ux_, fy - uy_, fz - uz_
    ux, uy, uz = ux_ + g1 * ex, uy_ + g1 * ey, uz_ + g1 * ez
    bx += g2 * (ry * ez - rz * ey)
    by += g2 * (rz * ex - rx * ez)
    bz += g2 * (rx * ey - ry * ex)
    if rest_gain > 0.0:   # at rest the gyro reads the bias: b = (1 − g_r)·b + g_r·l_ω
        bx = (1.0 - rest_gain) * bx + rest_gain * lgx
        by = (1.0 - rest_gain) * by + rest_gain * lgy
        bz = (1.0 - rest_gain) * bz + rest_gain * lgz
    # the gyro's scale: ∂u/∂m = (1 − g₁)·(A_r·∂u/∂m − w × A_r·u) + g₁·∂f/∂m, and the
    # accelerometer a/g = u + J·(m_true − m) + noise updates m (a scalar Kalman update),
    # the disturbance power s counted with its correlation time τ_c: s·2τ_c/dt a sample
    # a clipped sample's turn was not read: the past tells the scale nothing from there on
    if saturated:
        jux = juy = juz = jfx = jfy = jfz = 0.0
        x[J_F], x[J_F + 1], x[J_F + 2] = 0.0, 0.0, 0.0
    else:
        qx, qy, qz = turned(px, py, pz, s, k, kappa, x[J_U], x[J_U + 1], x[J_U + 2])
        jux = (1.0 - g1) * (qx - (wy * tz - wz * ty)) + g1 * jfx
        juy = (1.0 - g1) * (qy - (wz * tx - wx * tz)) + g1 * jfy
        juz = (1.0 - g1) * (qz - (wx * ty - wy * tx)) + g1 * jfz
    x[J_U], x[J_U + 1], x[J_U + 2] = jux, juy, juz
    tau = c[SCALE_CORRELATION]
    jj = jux * jux + juy * juy + juz * juz
    # before the first rest the bias is learned from motion, over T_b: m waits that long (at
    # a steady rate a bias and a scale error read alike); with T_b = 0, for a rest
    settled = x[REST_COUNT] > 0.0 or 0.0 < c[FOLLOW_TIME] <= clock
    if ok and tau > 0.0 and not saturated and jj > 0.0 and settled:
        # per-sample variance (in g²) of a/g: the white noise N_a²/dt, and the power s of
        # | |a| − g | (its white part too) counted as a disturbance correlated over τ_c,
        # and the angle a clip left unknown (P_c, rad²: for a unit vector, g²)
        noise = (c[ACCEL_NOISE] * c[ACCEL_NOISE] + 2.0 * tau * power) / (dt * g * g) + clip_var
        scale_var = x[SCALE_VAR]
        expected = noise + scale_var * jj   # the variance of the innovation along J
        change = scale_var * (jux * (mx - ux) + juy * (my - uy) + juz * (mz - uz)) / expected
        bound = min(SCALE_BOUND * c[SCALE_ERROR], MAX_SCALE)
        change = min(max(x[SCALE] + change, -bound), bound) - x[SCALE]
        x[SCALE] += change
        x[SCALE_VAR] = scale_var * noise / expected
        # u and f are what the new m would have made of the past: u + J_u·Δm, f + J_f·Δm
        ux, uy, uz = ux + jux * change, uy + juy * change, uz + juz * change
        x[F] += jfx * change
        x[F + 1] += jfy * change
        x[F + 2] += jfz * change
    x[U], x[U + 1], x[U + 2] = ux, uy, uz
    x[B], x[B + 1], x[B + 2] = bx, by, bz
    if c[DRIFT_NOISE_FACTOR] != 1.0:
        _drift(x, c, ok, px, py, pz, s, k, kappa, clock)
    if learning_gains:
        _accel_gains(x, c, ok, saturated, px, py, pz, s, k, kappa, read_x, read_y, read_z,
                     mx, my, mz, clock)
    return math.atan2(uy, uz)


@njit
def _accel_gains(x, c, ok: bool, saturated: bool, px: float, py: float, pz: float, s: float,
                 k: float, kappa: float, rx: float, ry: float, rz: float, mx: float,
                 my: float, mz: float, clock: float) -> None:
    """
    Advance the accelerometer's gain learning by one sample (r as read, m corrected; in g).

    Over a block, F = Σ A·m / n (the specific force averaged in the gyro-propagated frame,
    A the turn from each sample to now) is gravity alone, |F| = 1, for any motion whose
    velocity stays bounded: what the body's own accelerations add averages out there. With
    m = (1 + δ)·r each axis, F(Δδ) = F + Σ_i G_i·Δδ_i (G_i = Σ A·e_i·r_i / n), so
    1 − |F|² = H·Δδ with H_i = 2·F·G_i: a scalar Kalman update of δ a block. Its noise is
    the white noise of F, 2·N_a²/(g²·T), and the spread of |m| over the block (what the
    motion adds to F is at most the size of its accelerations, which |m| shows along
    gravity).
    """
    if not ok:
        _start_gain_block(x, clock)
    else:
        for column in range(3):
            j = GAIN_SUM + 3 * column
            x[j], x[j + 1], x[j + 2] = turned(px, py, pz, s, k, kappa, x[j], x[j + 1], x[j + 2])
        if saturated:
            x[GAIN_VALID] = 0.0
    x[GAIN_SUM] += rx
    x[GAIN_SUM + 4] += ry
    x[GAIN_SUM + 8] += rz
    norm = math.sqrt(mx * mx + my * my + mz * mz)
    x[GAIN_NORM] += norm
    x[GAIN_NORM + 1] += norm * norm
    x[GAIN_COUNT] += 1.0
    if clock - x[GAIN_START] < GAIN_BLOCK:
        return
    n = x[GAIN_COUNT]
    if x[GAIN_VALID] > 0.0 and n > 1.0:
        fx = fy = fz = 0.0
        for i in range(3):
            j = GAIN_SUM + 3 * i
            scale = (1.0 + x[GAIN + i]) / n
            fx += x[j] * scale
            fy += x[j + 1] * scale
            fz += x[j + 2] * scale
        h = [0.0, 0.0, 0.0]
        for i in range(3):
            j = GAIN_SUM + 3 * i
            h[i] = 2.0 * (fx * x[j] + fy * x[j + 1] + fz * x[j + 2]) / n
        residual = 1.0 - (fx * fx + fy * fy + fz * fz)
        mean = x[GAIN_NORM] / n
        spread = max(x[GAIN_NORM + 1] / n - mean * mean, 0.0)
        g = c[GRAVITY]
        expected = (2.0 * c[ACCEL_NOISE] * c[ACCEL_NOISE] / (g * g * (clock - x[GAIN_START]))
                    + spread)
        q = [0.0, 0.0, 0.0]
        for i in range(3):
            for j in range(3):
                q[i] += x[GAIN_VAR + 3 * i + j] * h[j]
            expected += h[i] * q[i]
        bound = SCALE_BOUND * c[GAIN_ERROR]
        for i in range(3):
            x[GAIN + i] = min(max(x[GAIN + i] + q[i] * residual / expected, -bound), bound)
            for j in range(3):
                x[GAIN_VAR + 3 * i + j] -= q[i] * q[j] / expected
    _start_gain_block(x, clock)


@njit
def _start_gain_block(x, clock: float) -> None:
    """Empty the gain learning's block sums and start the next block at ``clock`` (s)."""
    for i in range(9):
        x[GAIN_SUM + i] = 0.0
    x[GAIN_NORM] = x[GAIN_NORM + 1] = x[GAIN_COUNT] = 0.0
    x[GAIN_START] = clock
    x[GAIN_VALID] = 1.0


@njit
def _drift(x, c, ok: bool, px: float, py: float, pz: float, s: float, k: float,
           kappa: float, clock: float) -> None:
    """
    Advance the drift check by one sample: turn the frame; at a block's end compare f.

    (px, py, pz, s, k, κ) is the step's rotation A_r (:func:`rodrigues`), ``clock`` the
    filter's clock (s). A block's direction, the pre-filter f in the frame, is compared with
    the ones DRIFT_LAG_SHORT and DRIFT_LAG_LONG blocks before it, and the gyro noise factor
    of the gains is set from the two mean squared turns.
    """
    if not ok:   # a seed: the frame starts afresh; what the means learned is kept
        for i in range(6):
            x[DRIFT_AXES + i] = 1.0 if i % 4 == 0 else 0.0
        x[DRIFT_START] = clock
        x[DRIFT_BLOCKS] = 0.0
        return
    a, b = DRIFT_AXES, DRIFT_AXES + 3
    x[a], x[a + 1], x[a + 2] = turned(px, py, pz, s, k, kappa, x[a], x[a + 1], x[a + 2])
    x[b], x[b + 1], x[b + 2] = turned(px, py, pz, s, k, kappa, x[b], x[b + 1], x[b + 2])
    if clock - x[DRIFT_START] < DRIFT_BLOCK:
        return
    x[DRIFT_START] = clock
    # Gram–Schmidt on e_1, e_2 (rounding drifts them), and e_3 = e_1 × e_2
    n = math.sqrt(x[a] ** 2 + x[a + 1] ** 2 + x[a + 2] ** 2)
    e1x, e1y, e1z = x[a] / n, x[a + 1] / n, x[a + 2] / n
    d = e1x * x[b] + e1y * x[b + 1] + e1z * x[b + 2]
    e2x, e2y, e2z = x[b] - d * e1x, x[b + 1] - d * e1y, x[b + 2] - d * e1z
    n = math.sqrt(e2x * e2x + e2y * e2y + e2z * e2z)
    e2x, e2y, e2z = e2x / n, e2y / n, e2z / n
    x[a], x[a + 1], x[a + 2], x[b], x[b + 1], x[b + 2] = e1x, e1y, e1z, e2x, e2y, e2z
    e3x, e3y, e3z = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
    fx, fy, fz = x[F], x[F + 1], x[F + 2]
    wx = e1x * fx + e1y * fy + e1z * fz
    wy = e2x * fx + e2y * fy + e2z * fz
    wz = e3x * fx + e3y * fy + e3z * fz
    norm = math.sqrt(wx * wx + wy * wy + wz * wz)
    if norm == 0.0:
        return
    blocks = x[DRIFT_BLOCKS]
    size = DRIFT_LAG_LONG + 1   # the ring's length, in blocks
    slot = DRIFT_RING + 3 * int(blocks % size)
    x[slot], x[slot + 1], x[slot + 2] = wx / norm, wy / norm, wz / norm
    x[DRIFT_BLOCKS] = blocks + 1.0
    for lag, mean, pairs in ((DRIFT_LAG_SHORT, DRIFT_SHORT, DRIFT_PAIRS),
                             (DRIFT_LAG_LONG, DRIFT_LONG, DRIFT_PAIRS + 1)):
        if blocks >= lag:
            old = DRIFT_RING + 3 * int((blocks - lag) % size)
            turn = _angle(x[slot], x[slot + 1], x[slot + 2], x[old], x[old + 1], x[old + 2])
            count = min(x[pairs] + 1.0, DRIFT_MEMORY)
            x[pairs] = count
            x[mean] += (turn * turn - x[mean]) / count
    factor = 1.0
    if x[DRIFT_PAIRS + 1] >= DRIFT_LAG_LONG and x[DRIFT_LONG] > DRIFT_RATIO * x[DRIFT_SHORT]:
        factor = c[DRIFT_NOISE_FACTOR]
    if factor != x[DRIFT_FACTOR]:
        x[DRIFT_FACTOR] = factor
        x[CACHE_DT] = 0.0   # the gains are computed anew at the next sample
        x[CENTER] = 0.0


@njit
def _angle(ax: float, ay: float, az: float, bx: float, by: float, bz: float) -> float:
    """Return the angle (rad) between two unit vectors, exact at any size."""
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    return math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), ax * bx + ay * by + az * bz)


@njit
def unread_turn(nominal: float, dt: float, change: float) -> tuple[float, float]:
    """
    Return the variance (rad²) of the turn a step dt (s) left unread, and the new usual step.

    ``nominal`` is the usual step dt_n so far (s; 0 on the first step after a seed, which
    then sets it), ``change`` |Δω|² (rad²/s²) the squared change of the rate across the
    step. A step more than LOST_STEP usual ones long lost samples: a rate that changed
    linearly in between errs over the part not sampled by up to |Δω|·(dt − dt_n)/2. dt_n is
    a running median: it moves by NOMINAL_STEP_RATE of itself towards each new dt.
    """
    if nominal == 0.0:
        return 0.0, dt
    if dt > LOST_STEP * nominal:
        return 0.25 * change * (dt - nominal) ** 2, nominal * (1.0 + NOMINAL_STEP_RATE)
    return 0.0, nominal * (1.0 + NOMINAL_STEP_RATE if dt > nominal else 1.0 - NOMINAL_STEP_RATE)


@njit
def _clipped(x, side: int, value: float, previous: float, ok: bool) -> bool:
    """
    Return True when the reading on a side (rad/s, that side's sign taken off) is clipped.

    ``previous`` is the axis's reading before it, the same way round; ``ok`` is False on a
    seed, whose previous reading is none (a run starting there was not seen entered). A
    level found restores m and P_m to what they were before the side's first flat run at a
    peak of 125 °/s or more (or the run, or new peak, that revealed it, if it had none).
    """
    level = x[CLIP_LEVEL + side]
    if level > 0.0:
        return value >= level
    step = value - previous if ok else 0.0
    if value > x[PEAK_TOP + side]:
        x[PEAK_TOP + side] = value
        x[PEAK_SAME + side] = 1.0
    elif value == x[PEAK_TOP + side]:
        x[PEAK_SAME + side] = x[PEAK_SAME + side] + 1.0 if ok and value == previous else 1.0
    else:
        x[PEAK_SAME + side] = 0.0
    peak = x[PEAK + side]
    if not ok:
        x[PEAK_RUN + side] = 0.0   # a run does not go on across a gap
    if value > peak * (1.0 + CLIP_TOLERANCE):   # a new peak: the count starts afresh
        x[PEAK + side] = peak = value
        x[PEAK_RUN + side] = 1.0
        x[PEAK_EPISODES + side] = 0.0
        x[PEAK_ENTRY + side] = step
        x[PEAK_STEP + side] = 0.0
        _save_scale(x, side)
    elif value >= peak * (1.0 - CLIP_TOLERANCE):   # at the peak
        if x[PEAK_RUN + side] == 0.0:   # a run back at the peak
            _save_scale(x, side)
            x[PEAK_ENTRY + side] = step
            x[PEAK_STEP + side] = 0.0
        else:
            x[PEAK_STEP + side] = max(x[PEAK_STEP + side], abs(step))
        x[PEAK_RUN + side] += 1.0
        if (x[PEAK_RUN + side] == EPISODE_RUN
                and x[PEAK_ENTRY + side] > CLIP_STEEPNESS * x[PEAK_STEP + side]):
            x[PEAK_EPISODES + side] += 1.0
            if peak >= MIN_FULL_SCALE:   # a run that could be a clip: m is kept from before it
                x[FLAT_RUNS + side] += 1.0
    else:
        x[PEAK_RUN + side] = 0.0
    if x[PEAK_TOP + side] >= MIN_FULL_SCALE and x[PEAK_SAME + side] >= CLIP_RUN:
        x[CLIP_LEVEL + side] = x[PEAK_TOP + side] * (1.0 - CLIP_TOLERANCE)
    elif peak >= MIN_FULL_SCALE and x[PEAK_EPISODES + side] >= CLIP_EPISODES:
        x[CLIP_LEVEL + side] = peak * (1.0 - CLIP_TOLERANCE)
    else:
        return False
    _restore_scale(x, side)
    return True


@njit
def _save_scale(x, side: int) -> None:
    """Keep m and P_m in the side's snapshot, unless a flat run came since the last one."""
    if x[FLAT_RUNS + side] == 0.0:
        x[SCALE_SAVED + 2 * side] = x[SCALE]
        x[SCALE_SAVED + 2 * side + 1] = x[SCALE_VAR]
        x[SAVED_AT + side] = x[CLOCK]


@njit
def _restore_scale(x, side: int) -> None:
    """
    Restore m and P_m from the side's snapshot, and pass it to every later snapshot.

    The other sides of a motion that clips read its clipped turns too: a snapshot they took
    after this one holds what those readings taught m.
    """
    m, variance = x[SCALE_SAVED + 2 * side], x[SCALE_SAVED + 2 * side + 1]
    saved = x[SAVED_AT + side]
    x[SCALE], x[SCALE_VAR] = m, variance
    for other in range(SIDES):
        if x[SAVED_AT + other] > saved:
            x[SCALE_SAVED + 2 * other], x[SCALE_SAVED + 2 * other + 1] = m, variance
            x[SAVED_AT + other] = saved


@njit
def _cache(x, c, dt: float) -> None:
    """
    Compute what depends on dt (s) alone into the state's cache.

    Near the expansion point dt_c the exponentials exp(−a·dt) are exp(−a·dt_c) times the
    series of exp(−a·(dt − dt_c)); farther away dt becomes the new expansion point.
    """
    noise = c[ACCEL_NOISE] * c[ACCEL_NOISE]
    r = noise / (c[GRAVITY] * c[GRAVITY])
    q_g = (c[GYRO_NOISE] * x[DRIFT_FACTOR]) ** 2
    q_b = c[BIAS_WALK] * c[BIAS_WALK]
    center = x[CENTER]
    if center <= 0.0 or abs(dt - center) * x[MAX_RATE] > EXPANSION_RANGE:
        x[RATES] = 1.0 / c[WINDOW]
        x[RATES + 1] = 1.0 / c[REST_FILTER]
        x[RATES + 2] = c[BIAS_WALK] / c[GYRO_NOISE] if c[GYRO_NOISE] > 0.0 else 0.0
        x[RATES + 3] = 1.0 / c[LOWPASS_TIME] if c[LOWPASS_TIME] > 0.0 else 0.0
        x[K2] = math.sqrt(q_b / r)
        x[RATES + 4] = math.sqrt(q_g / r + 2.0 * x[K2])   # k₁
        x[MAX_RATE] = max(x[RATES], x[RATES + 1], x[RATES + 2], x[RATES + 3], x[RATES + 4])
        x[CENTER] = center = dt
        for i in range(5):
            x[CENTER_EXP + i] = math.exp(-x[RATES + i] * dt)
            x[CENTER_EXPM1 + i] = -math.expm1(-x[RATES + i] * dt)
    delta = dt - center
    x[CACHE_DT] = dt
    x[BETA_POWER] = x[CENTER_EXP] - _change(x, 0, delta)
    x[BETA_REST] = x[CENTER_EXP + 1] - _change(x, 1, delta)
    x[REST_FLOOR] = x[CENTER_EXPM1 + 2] + _change(x, 2, delta) if c[GYRO_NOISE] > 0.0 else 1.0
    x[K_LOWPASS] = x[CENTER_EXPM1 + 3] + _change(x, 3, delta)
    x[STEADY_ANGLE] = x[CENTER_EXPM1 + 4] + _change(x, 4, delta)
    x[STEADY_BIAS] = min(x[K2] * dt, bias_gain_bound(x[STEADY_ANGLE], dt))
    q = q_g * dt                       # the reference stage's gain, as in steady_gains
    r_k = r / dt
    prior = 0.5 * (q + math.sqrt(q * q + 4.0 * q * r_k))
    x[STEADY_REF] = prior / (prior + r_k)


@njit
def _change(x, i: int, delta: float) -> float:
    """Return exp(−a·dt_c)·(1 − exp(−a·δ)) for rate i, by the series to third order in a·δ."""
    u = x[RATES + i] * delta
    return x[CENTER_EXP + i] * (u - 0.5 * u * u + u * u * u / 6.0)


@njit
def run(x, c, ok, dt, gyro, accel, angle, bias) -> None:
    """
    Run :func:`step` over every sample, writing θ (rad) to angle and b (rad/s) to bias.

    ``ok`` (N,) bool and ``dt`` (N,) s are the step kinds and sizes, gyro (N, 3) rad/s and
    accel (N, 3) m/s² the readings, angle (N,) and bias (N, 3) the outputs.
    """
    for i in range(len(dt)):
        angle[i] = step(x, c, ok[i], dt[i], gyro[i, 0], gyro[i, 1], gyro[i, 2],
                        accel[i, 0], accel[i, 1], accel[i, 2])
        bias[i, 0] = x[B]
        bias[i, 1] = x[B + 1]
        bias[i, 2] = x[B + 2]


@njit
def run_figures(x, c, ok, dt, gyro, accel, angle, bias, bias_var, rest_bias, bias_yz,
                scale) -> None:
    """
    Run :func:`step` over every sample as :func:`run`, writing what the smoother reads.

    θ (N,) rad, the learned x bias b_x (N,) rad/s, P_b (N,) rad²/s², the x rest bias b_r,x
    (N,) rad/s, the learned y and z biases (N, 2) rad/s and the learned scale m (N,) after
    each sample. It lives here, beside step, because numba's cache of a compiled caller is
    not refreshed when a function it inlines from another file changes.
    """
    for i in range(len(dt)):
        angle[i] = step(x, c, ok[i], dt[i], gyro[i, 0], gyro[i, 1], gyro[i, 2],
                        accel[i, 0], accel[i, 1], accel[i, 2])
        bias[i] = x[B]
        bias_var[i] = x[BIAS_VAR]
        rest_bias[i] = x[REST_BIAS]
        bias_yz[i, 0] = x[B + 1]
        bias_yz[i, 1] = x[B + 2]
        scale[i] = x[SCALE]


@njit
def accel_path(rate, signal, dt, restart, missed, accel_var, k1, k2, lowpass_time, backward,
               seed_y, seed_z, seeded, out_y, out_z, scratch) -> None:
    """
    Run H(s) of :func:`minseg_tilt.core.smoother.zero_phase_tilt` in the gyro-propagated frame.

    ``scratch`` (3, 3) holds the 3-vectors f, y and z while it runs.

    Forward in time, the step into sample i turns the pre-filter f, the estimate y and its
    rate z by exp(−[ω(i)·dt(i)]×) (the filter's own rotation); ``backward``, the step from
    i + 1 back to i undoes step i + 1 and z is the rate in reversed time. Then
    f = (1 − k_f)·f + k_f·a, y⁻ = y + dt·z, e = f − y⁻, y = y⁻ + g₁·e, z = z + g₂·e with
    k_f = 1 − exp(−dt/T_f), g₁ = 1 − exp(−k₁dt), g₂ = k₂dt (at most
    :func:`bias_gain_bound`, as the filter's). A run starts at each restart
    (``restart`` True on a sample whose step in is not integrated; backward, on the sample
    before it and on the last one): ``seeded``, from f = y = seed_y and z = seed_z with the
    steady gains; else from f = y = the signal and z = 0 with the growing-memory gains of
    n samples, max(g₁, 2(2n − 1)/(n(n + 1))) and max(g₂, 6/(n(n + 1)dt)), until they fall
    below the steady ones. The missed angle of clipped steps, P_c += missed, raises k_f and
    g₁ to at least P_c/(P_c + accel_var) and is then reduced by that Kalman update. z is
    read and written in forward time in both directions.
    """
    n = len(dt)
    f, y, z = scratch[0], scratch[1], scratch[2]
    count = 0.0
    clip_var = 0.0   # P_c, rad²
    direction = -1.0 if backward else 1.0
    for m in range(n):
        i = n - 1 - m if backward else m
        step_index = i + 1 if backward else i
        if step_index >= n or step_index == 0 or restart[step_index]:
            for j in range(3):
                f[j] = y[j] = seed_y[i, j] if seeded else signal[i, j]
                z[j] = direction * seed_z[i, j] if seeded else 0.0
                out_y[i, j], out_z[i, j] = y[j], direction * z[j]
            count = math.inf if seeded else 1.0
            clip_var = 0.0
            continue
        step = dt[step_index]
        turn = -direction * step
        px, py, pz = (turn * rate[step_index, 0], turn * rate[step_index, 1],
                      turn * rate[step_index, 2])
        sine, cosine_share, cosine = rodrigues(px, py, pz)
        f[0], f[1], f[2] = turned(px, py, pz, sine, cosine_share, cosine, f[0], f[1], f[2])
        y[0], y[1], y[2] = turned(px, py, pz, sine, cosine_share, cosine, y[0], y[1], y[2])
        z[0], z[1], z[2] = turned(px, py, pz, sine, cosine_share, cosine, z[0], z[1], z[2])
        k_f = -math.expm1(-step / lowpass_time) if lowpass_time > 0.0 else 1.0
        g1 = -math.expm1(-k1 * step)
        g2 = min(k2 * step, bias_gain_bound(g1, step))
        clip_var += missed[step_index]
        if clip_var > 0.0:
            gain = clip_var / (clip_var + accel_var[i])
            clip_var = 0.0 if clip_var * (1.0 - gain) < 1e-12 else clip_var * (1.0 - gain)
            k_f = max(k_f, gain)
            g1 = max(g1, gain)
        if count < math.inf:
            count += 1.0
            memory = count * (count + 1.0)
            g1 = min(max(g1, 2.0 * (2.0 * count - 1.0) / memory), 1.0)
            g2 = max(g2, 6.0 / (memory * step))
        for j in range(3):
            f[j] = (1.0 - k_f) * f[j] + k_f * signal[i, j]
            predicted = y[j] + step * z[j]
            error = f[j] - predicted
            y[j] = predicted + g1 * error
            z[j] += g2 * error
            out_y[i, j], out_z[i, j] = y[j], direction * z[j]


@njit
def unread_turns(rate, dt, seed, missed) -> None:
    """
    Write to missed (N,) the variance (rad²) of the turn each step's lost samples left unread.

    The causal filter's rule (:func:`unread_turn`) over a recording, with its
    running usual step started afresh at each seed (``seed`` (N,) True where a stretch
    starts): a rate (N, 3) rad/s that changed by Δω across a step dt (N,) s more than
    LOST_STEP usual steps long errs by up to |Δω|·(dt − dt_n)/2.
    """
    nominal = 0.0
    for i in range(len(dt)):
        missed[i] = 0.0
        if i == 0 or seed[i]:
            nominal = 0.0
            continue
        change = ((rate[i, 0] - rate[i - 1, 0]) ** 2 + (rate[i, 1] - rate[i - 1, 1]) ** 2
                  + (rate[i, 2] - rate[i - 1, 2]) ** 2)
        missed[i], nominal = unread_turn(nominal, dt[i], change)


@njit
def ratchet_peak(reading) -> float:
    """Return the kernel's peak of readings (N,): one past it by CLIP_TOLERANCE is the new one."""
    peak = 0.0
    for value in reading:
        if value > peak * (1.0 + CLIP_TOLERANCE):
            peak = value
    return peak
