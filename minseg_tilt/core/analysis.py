"""
The lab's measurement table from a recorded session, with the estimation core the nodes run.

From the IMU samples (stamps s, gyro rad/s, accelerometer m/s², body frame) it finds the
still parts (:func:`minseg_tilt.core.calibration.rest_mask`) and measures there the gyro
bias and noise (lab Tasks 2 and 3), the time the uncompensated gyro angle takes to drift 1°
(Task 5) and the accelerometer offsets where the robot lies flat (Task 11). It replays the
samples through each estimator's ``batch`` (the numbers the nodes publish), compares them
with recorded estimates, scores each against a reference angle (Tasks 6, 8, 10) and sweeps
the complementary filter's alpha, naming the best.

The reference is the measured truth where the session has one. Every session also gets the
offline smoother's tilt (:mod:`minseg_tilt.core.smoother`, with the Kalman filter's
parameters) and each estimator is scored against it too: on a bag from the board, which has
no truth, that is the only score there is, an RMS difference from the smoothed reference,
not a measured truth, given beside the reference's own RMS standard deviation.
"""

from dataclasses import dataclass, field, fields, replace
import math

from minseg_tilt.core.calibration import rest_mask, rest_segments, RestCriteria
from minseg_tilt.core.estimators import (AccelTilt, ComplementaryFilter, EstimatorParams,
                                         GyroIntegrator, time_constant, wrap_angle)
from minseg_tilt.core.kalman import KalmanParams, TiltKalman
from minseg_tilt.core.recordings import rms_error_deg, score_mask
from minseg_tilt.core.scaling import STANDARD_GRAVITY
from minseg_tilt.core.smoother import smooth, Smoothed, within_two_sigma
import numpy as np

# estimate name (tilt/<name>) -> (estimator class, parameter class, node name)
ESTIMATORS = {
    'gyro': (GyroIntegrator, EstimatorParams, 'gyro_estimator'),
    'accel': (AccelTilt, EstimatorParams, 'accel_estimator'),
    'complementary': (ComplementaryFilter, EstimatorParams, 'complementary_estimator'),
    'kalman': (TiltKalman, KalmanParams, 'kalman_estimator'),
}
FLAT_TILT = math.radians(10.0)   # rad; a still part flatter than this gives the offsets
DRIFT_ANGLE = math.radians(1.0)  # rad, Task 5's figure of merit
MATCH_TOLERANCE = 1e-9           # rad; replayed and recorded estimates agree within this
REFERENCE_LABEL = 'against the smoothed reference, not a measured truth'


@dataclass
class SessionData:
    """
    A recorded session: the IMU samples, the reference angle, recorded estimates.

    ``truth`` is aligned with the samples (NaN where unknown); ``recorded`` holds each
    recorded ``tilt/<name>`` topic's values in the order they were published. ``pitch`` and
    ``movement``, where a recording has them, narrow the samples scored (score_mask).
    """

    source: str
    t: np.ndarray        # (N,) s, the samples' stamps
    gyro: np.ndarray     # (N, 3) rad/s
    accel: np.ndarray    # (N, 3) m/s²
    truth: np.ndarray    # (N,) rad
    recorded: dict[str, np.ndarray] = field(default_factory=dict)
    pitch: np.ndarray | None = None     # (N,) rad, a recording's truth_pitch_rad column
    movement: np.ndarray | None = None  # (N,) 0/1, a recording's movement column


def make_params(name: str, values: dict) -> EstimatorParams | KalmanParams:
    """Return the parameters of estimator ``name`` from the values its class knows."""
    params_class = ESTIMATORS[name][1]
    known = {f.name for f in fields(params_class)}
    return params_class(**{k: v for k, v in values.items() if k in known})


def params_from_ros_yaml(document: dict) -> dict[str, dict]:
    """
    Return each estimator's parameter values from a ``--params-file`` YAML document.

    ``/**`` applies to every node, a node's own section (``complementary_estimator`` or
    ``/complementary_estimator``) to that node; as ROS applies the file, the sections are
    taken in the order they appear, a later one overriding an earlier one.
    """
    values = {}
    for name, (_, _, node) in ESTIMATORS.items():
        values[name] = {}
        for key, entry in document.items():
            if key in ('/**', node, '/' + node) and isinstance(entry, dict):
                values[name].update(entry.get('ros__parameters') or {})
    return values


@dataclass(frozen=True)
class StillParts:
    """The samples at rest and what they measure (rad/s, m/s², per axis x y z)."""

    mask: np.ndarray
    segments: list[tuple[int, int]]
    duration: float                           # s at rest in total
    gyro_bias: tuple[float, float, float]     # rad/s
    gyro_noise: tuple[float, float, float]    # rad/s, one sample's standard deviation
    accel_noise: tuple[float, float, float]   # m/s²


def still_parts(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
                criteria: RestCriteria = RestCriteria(), min_duration: float = 1.0
                ) -> StillParts:
    """
    Return the still parts of at least ``min_duration`` s, trimmed by a rest window each end.

    The bias is the mean rate over them; the noise the pooled standard deviation about each
    part's own mean (so a part standing and a part lying flat do not count as noise).
    """
    raw = rest_mask(t, gyro, accel, criteria)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    trim = int(round(criteria.window / dt)) if dt > 0.0 else 0
    segments = [(a + trim, b - trim) for a, b in rest_segments(raw)
                if b - trim > a + trim and t[b - trim - 1] - t[a + trim] >= min_duration]
    mask = np.zeros(len(t), dtype=bool)
    for a, b in segments:
        mask[a:b] = True
    nan3 = (math.nan,) * 3
    if not segments:
        return StillParts(mask, [], 0.0, nan3, nan3, nan3)
    gyro_dev = np.concatenate([gyro[a:b] - gyro[a:b].mean(axis=0) for a, b in segments])
    accel_dev = np.concatenate([accel[a:b] - accel[a:b].mean(axis=0) for a, b in segments])
    dof = max(1, len(gyro_dev) - len(segments))
    duration = float(sum(t[b - 1] - t[a] for a, b in segments))
    return StillParts(
        mask, segments, duration,
        tuple(float(v) for v in gyro[mask].mean(axis=0)),
        tuple(float(v) for v in np.sqrt((gyro_dev ** 2).sum(axis=0) / dof)),
        tuple(float(v) for v in np.sqrt((accel_dev ** 2).sum(axis=0) / dof)))


def flat_offsets(accel: np.ndarray, still: StillParts) -> tuple[float, float, int]:
    """
    Return (a_y offset, a_z offset) in m/s² over the still parts lying flat, and their count.

    Lying flat, a_y should read 0 and a_z 1 g (lab Task 11); NaN when no part is flat.
    """
    flat = [(a, b) for a, b in still.segments
            if abs(math.atan2(accel[a:b, 1].mean(), accel[a:b, 2].mean())) < FLAT_TILT]
    if not flat:
        return math.nan, math.nan, 0
    samples = np.concatenate([accel[a:b] for a, b in flat])
    return (float(samples[:, 1].mean()), float(samples[:, 2].mean() - STANDARD_GRAVITY),
            len(flat))


@dataclass(frozen=True)
class Drift:
    """Task 5: how fast the integrated gyro angle drifts while the robot is still."""

    rate: float               # rad/s, the bias the raw integral drifts with
    time_to_1deg: float       # s, 1° / |rate|
    measured_time: float      # s, first 1° of the raw integral in the longest still part
    residual_rate: float      # rad/s left after subtracting the configured gyro_bias
    residual_time: float      # s, 1° / |residual_rate|


def _time_to(angle: float, rate: float) -> float:
    return angle / abs(rate) if rate != 0.0 and math.isfinite(rate) else math.inf


def drift(t: np.ndarray, gyro: np.ndarray, still: StillParts, gyro_bias: float) -> Drift:
    """Return the drift of the gyro integral (eq. 2.2) over the still parts."""
    rate = still.gyro_bias[0]
    measured = math.nan
    if still.segments:
        a, b = max(still.segments, key=lambda s: t[s[1] - 1] - t[s[0]])
        angle = GyroIntegrator.batch(t[a:b], gyro[a:b], np.zeros((b - a, 3)))
        crossed = np.flatnonzero(np.abs(angle) >= DRIFT_ANGLE)
        if len(crossed):
            measured = float(t[a + crossed[0]] - t[a])
    residual = rate - gyro_bias
    return Drift(rate, _time_to(DRIFT_ANGLE, rate), measured, residual,
                 _time_to(DRIFT_ANGLE, residual))


def replay(data: SessionData, params: dict[str, EstimatorParams | KalmanParams]
           ) -> dict[str, np.ndarray]:
    """Return each estimator's batch estimate (rad, NaN where skipped) of the samples."""
    return {name: ESTIMATORS[name][0].batch(data.t, data.gyro, data.accel, params[name])
            for name in params}


@dataclass(frozen=True)
class Agreement:
    """
    A recorded estimate against its replay: counts and the largest difference (rad).

    ``late`` is the number of samples the node missed at the start (it was started after
    the recording): the replay then starts, fresh, that many samples later.
    """

    recorded: int
    replayed: int
    max_difference: float
    late: int = 0

    @property
    def matches(self) -> bool:
        """Return True when both have every sample and agree within MATCH_TOLERANCE."""
        return self.recorded == self.replayed and self.max_difference <= MATCH_TOLERANCE


def agreement(recorded: np.ndarray, replayed: np.ndarray, late: int = 0) -> Agreement:
    """Compare a recorded estimate (one value per published sample) with its replay."""
    published = replayed[np.isfinite(replayed)]
    n = min(len(published), len(recorded))
    difference = np.abs(wrap_angle(np.asarray(recorded[:n]) - published[:n]))
    return Agreement(len(recorded), len(published),
                     float(difference.max()) if n else math.nan, late)


def compare_recorded(data: SessionData, name: str, params, replayed: np.ndarray
                     ) -> tuple[Agreement, np.ndarray]:
    """
    Return how a recorded estimate agrees with its replay, and the replay it was matched to.

    With fewer recorded values than replayed ones, the node may have joined late: the
    estimator is replayed again from the sample that leaves as many values as recorded.
    """
    recorded = data.recorded[name]
    result = agreement(recorded, replayed)
    if result.matches or not 0 < result.recorded < result.replayed:
        return result, replayed
    finite = np.flatnonzero(np.isfinite(replayed))
    start = int(finite[result.replayed - result.recorded])
    late = np.full(len(replayed), np.nan)
    late[start:] = ESTIMATORS[name][0].batch(data.t[start:], data.gyro[start:],
                                             data.accel[start:], params)
    late_result = agreement(recorded, late, start)
    return (late_result, late) if late_result.matches else (result, replayed)


def published_on_samples(recorded: np.ndarray, replayed: np.ndarray) -> np.ndarray:
    """Return a recorded estimate placed on the samples its replay published on (NaN else)."""
    out = np.full(len(replayed), np.nan)
    where = np.flatnonzero(np.isfinite(replayed))
    n = min(len(where), len(recorded))
    out[where[:n]] = recorded[:n]
    return out


@dataclass(frozen=True)
class SweepPoint:
    """One alpha of the sweep: RMS errors (°) against the truth and the reference, τ (s)."""

    alpha: float
    rms_deg: float              # against the truth, NaN without one
    time_constant: float
    reference_rms_deg: float = math.nan   # against the smoothed reference

    @property
    def score_deg(self) -> float:
        """Return the RMS error the sweep is ranked by: the truth's, else the reference's."""
        return self.rms_deg if math.isfinite(self.rms_deg) else self.reference_rms_deg


def alpha_sweep(data: SessionData, params: EstimatorParams, alphas: list[float],
                mask: np.ndarray, reference: np.ndarray | None = None,
                reference_mask: np.ndarray | None = None) -> list[SweepPoint]:
    """
    Return the complementary filter's RMS error for each alpha.

    Against the truth over ``mask`` and, given a ``reference`` angle (rad), against it over
    ``reference_mask``.
    """
    dt = float(np.median(np.diff(data.t))) if len(data.t) > 1 else math.nan
    sample_time = params.sample_time or dt
    points = []
    for alpha in alphas:
        estimate = ComplementaryFilter.batch(data.t, data.gyro, data.accel,
                                             replace(params, alpha=alpha))
        against_reference = (rms_error_deg(estimate, reference, reference_mask)
                             if reference is not None else math.nan)
        points.append(SweepPoint(alpha, rms_error_deg(estimate, data.truth, mask),
                                 time_constant(alpha, sample_time), against_reference))
    return points


def best_alpha(points: list[SweepPoint]) -> SweepPoint | None:
    """Return the sweep point with the smallest finite score_deg, or None."""
    finite = [p for p in points if math.isfinite(p.score_deg)]
    return min(finite, key=lambda p: p.score_deg) if finite else None


@dataclass(frozen=True)
class Reference:
    """
    The smoothed tilt as a reference: the estimate, where it is scored, how far to trust it.

    ``rms_std_deg`` is the RMS of its standard deviation over the samples scored against
    it; with a truth, ``rms_deg`` is its own RMS error and ``within_two_sigma`` the fraction
    of samples whose error lies within ±2σ (about 0.95 when σ is honest).
    """

    smoothed: Smoothed
    mask: np.ndarray
    rms_std_deg: float
    rms_deg: float = math.nan
    within_two_sigma: float = math.nan


def smoothed_reference(data: SessionData, params: KalmanParams, scored: np.ndarray
                       ) -> Reference:
    """Return the smoother's tilt of the session and its figures (see Reference)."""
    smoothed = smooth(data.t, data.gyro, data.accel, params)
    if not len(data.t):
        return Reference(smoothed, np.zeros(0, dtype=bool), math.nan)
    mask = score_mask(data.t, smoothed.tilt, data.pitch, data.movement)
    rms_std = (math.degrees(math.sqrt(float(np.mean(smoothed.std[mask] ** 2))))
               if mask.any() else math.nan)
    if not scored.any():
        return Reference(smoothed, mask, rms_std)
    return Reference(smoothed, mask, rms_std, rms_error_deg(smoothed.tilt, data.truth, scored),
                     within_two_sigma(smoothed, data.truth, scored))


@dataclass
class Analysis:
    """Everything ``analyze`` reports about one session."""

    data: SessionData
    params: dict[str, EstimatorParams | KalmanParams]
    still: StillParts
    offsets: tuple[float, float, int]
    drift: Drift
    estimates: dict[str, np.ndarray]           # replayed, on the samples
    agreements: dict[str, Agreement]
    rms_deg: dict[str, float]                  # replayed estimates against the truth
    recorded_rms_deg: dict[str, float]         # recorded estimates against the truth
    sweep: list[SweepPoint]
    scored: np.ndarray                         # mask of the samples scored
    reference: Reference                       # the smoothed tilt
    reference_rms_deg: dict[str, float]        # replayed estimates against the reference

    @property
    def has_truth(self) -> bool:
        """Return True when some sample is scored against a measured truth."""
        return bool(self.scored.any())

    @property
    def best(self) -> SweepPoint | None:
        """Return the best alpha of the sweep."""
        return best_alpha(self.sweep)


def analyze(data: SessionData, params: dict[str, EstimatorParams | KalmanParams],
            alphas: list[float] = (), criteria: RestCriteria = RestCriteria()) -> Analysis:
    """Measure, replay, compare and score one session (see the module docstring)."""
    still = still_parts(data.t, data.gyro, data.accel, criteria)
    estimates = replay(data, params)
    scored = (score_mask(data.t, data.truth, data.pitch, data.movement) if len(data.t)
              else np.zeros(0, dtype=bool))
    agreements, recorded_rms = {}, {}
    order = list(ESTIMATORS)
    for name in sorted(data.recorded, key=lambda n: (order.index(n) if n in order else 99, n)):
        values = data.recorded[name]
        if name in estimates:
            agreements[name], matched = compare_recorded(data, name, params[name],
                                                         estimates[name])
            on_samples = published_on_samples(values, matched)
            recorded_rms[name] = rms_error_deg(on_samples, data.truth, scored & np.isfinite(
                on_samples))
    rms = {name: rms_error_deg(values, data.truth, scored) for name, values in estimates.items()}
    reference = smoothed_reference(data, params.get('kalman', KalmanParams()), scored)
    tilt, within = reference.smoothed.tilt, reference.mask
    against_reference = {name: rms_error_deg(values, tilt, within)
                         for name, values in estimates.items()}
    base = params.get('complementary', EstimatorParams())
    sweep = alpha_sweep(data, base, list(alphas), scored, tilt, within) if alphas else []
    return Analysis(
        data=data, params=params, still=still, offsets=flat_offsets(data.accel, still),
        drift=drift(data.t, data.gyro, still, params.get('gyro', EstimatorParams()).gyro_bias),
        estimates=estimates, agreements=agreements, rms_deg=rms,
        recorded_rms_deg=recorded_rms, sweep=sweep, scored=scored, reference=reference,
        reference_rms_deg=against_reference)
