"""Tests of the fixed-interval smoother: both passes, their weights, the bridge, robustness."""

import math
from pathlib import Path

from minseg_tilt.core import kalman_kernel as kernel
from minseg_tilt.core import smoother
from minseg_tilt.core.estimators import wrap_angle
from minseg_tilt.core.kalman import KalmanParams, TiltKalman
from minseg_tilt.core.recordings import find_recordings, load_recording, score
from minseg_tilt.core.recordings import rms_error_deg, score_mask
from minseg_tilt.core.scaling import SATURATION_FRACTION
from minseg_tilt.core.simulation import Hold, lab_session, Move, SensorModel, Session
from minseg_tilt.core.simulation import simulate, still_session, Sway
from minseg_tilt.core.smoother import recovery, smooth, steady_state
from minseg_tilt.core.smoother import within_two_sigma
import numpy as np
import pytest
from scipy.linalg import expm

DATA = Path(__file__).resolve().parents[2] / 'shared' / 'data'
MODEL = SensorModel()
# the lab's calibration of the simulated MinSeg (Preparation 8, Task 11)
CALIBRATED = KalmanParams(gyro_bias=MODEL.gyro_bias[0], accel_bias_y=MODEL.accel_offset[1],
                          accel_bias_z=MODEL.accel_offset[2])


def still_sim(rate=100.0, seconds=60.0, angle=-math.pi / 2):
    return simulate(still_session(seconds, angle), rate,
                    SensorModel(accel_offset_counts=(0.0, 0.0, 0.0)))


def test_recovery_is_the_closed_loop_of_the_angle_and_bias_model():
    params = KalmanParams()
    r, k1 = steady_state(params)
    k2 = math.sqrt(params.gyro_bias_walk ** 2 / r)
    loop = np.array([[-k1, -1.0], [k2, 0.0]])
    times = np.array([0.0, 0.5, 3.0, 10.0, 40.0])
    expected = [(expm(loop * t) @ [1.0, 0.0])[0] for t in times]
    np.testing.assert_allclose(recovery(times, params), expected, atol=1e-12)


@pytest.mark.parametrize('noise_density', [0.005, 0.015, 0.5])   # deg/s/√Hz
def test_recovery_is_the_closed_loop_at_any_time_for_any_gyro_noise(noise_density):
    params = KalmanParams(gyro_noise_density=math.radians(noise_density))
    r, k1 = steady_state(params)
    k2 = math.sqrt(params.gyro_bias_walk ** 2 / r)
    loop = np.array([[-k1, -1.0], [k2, 0.0]])
    times = np.array([0.0, 0.7, 5.0, 60.0, 600.0])
    expected = [(expm(loop * t) @ [1.0, 0.0])[0] for t in times]
    np.testing.assert_allclose(recovery(times, params), expected, rtol=1e-9, atol=1e-12)
    assert np.all(np.isfinite(recovery(np.array([1e4, 1e6]), params)))


def path_response(params, frequency):
    """Return H(j·2πf) of the causal filter's accelerometer path (pre-filter and loop)."""
    r, k1 = steady_state(params)
    k2 = math.sqrt(params.gyro_bias_walk ** 2 / r)
    s = 2j * math.pi * frequency
    return (k1 * s + k2) / ((params.accel_lowpass_time * s + 1.0) * (s * s + k1 * s + k2))


def level(angle):
    """Return the specific force (N, 3) m/s² of a sensor at rest tilted by angle (rad)."""
    return 9.80665 * np.column_stack([np.zeros(len(angle)), np.sin(angle), np.cos(angle)])


def test_the_accelerometer_path_is_run_forward_and_backward_without_phase_lag():
    # a still gyro and a slowly swinging accelerometer direction: the result is the swing
    # times |H|², in phase (the causal path alone would lag it by the phase of H)
    params = KalmanParams()
    rate, n, frequency = 100.0, 60000, 0.05
    t = np.arange(n) / rate
    angle = 0.1 * np.sin(2.0 * math.pi * frequency * t)
    tilt = smoother.zero_phase_tilt(np.zeros((n, 3)), level(angle), np.full(n, 1.0 / rate),
                                    np.zeros(n, dtype=bool), params)
    gain = abs(path_response(params, frequency)) ** 2
    assert 0.5 < gain < 0.99
    middle = slice(n // 4, 3 * n // 4)
    np.testing.assert_allclose(tilt[middle], gain * angle[middle], rtol=0, atol=1e-3 * 0.1)


def test_the_zero_phase_variance_is_what_white_noise_through_the_path_gives():
    params = KalmanParams()
    rate, n = 100.0, 400000
    dt, restart = np.full(n, 1.0 / rate), np.zeros(n, dtype=bool)
    middle = slice(20000, n - 20000)
    rng = np.random.default_rng(1)
    r, _ = steady_state(params)
    noise = 100.0 * r                               # rad²·s: white accelerometer direction
    angle = rng.normal(0.0, math.sqrt(noise * rate), n)
    tilt = smoother.zero_phase_tilt(np.zeros((n, 3)), level(angle), dt, restart, params)
    expected = smoother.zero_phase_variance(noise, params) - smoother.zero_phase_variance(
        0.0, params)
    assert np.var(tilt[middle]) == pytest.approx(expected, rel=0.1)
    # the gyro's white noise and bias walk (30 times the model's), a still accelerometer
    white = rng.normal(0.0, params.gyro_noise_density * math.sqrt(rate), n)
    walk = np.cumsum(rng.normal(0.0, params.gyro_bias_walk / math.sqrt(rate), n))
    gyro = 30.0 * np.column_stack([white + walk, np.zeros(n), np.zeros(n)])
    tilt = smoother.zero_phase_tilt(gyro, level(np.zeros(n)), dt, restart, params)
    expected = 900.0 * smoother.zero_phase_variance(0.0, params)
    assert np.var(tilt[middle]) == pytest.approx(expected, rel=0.25)


def test_the_first_second_after_each_restart_is_as_good_as_a_one_sided_filter_with_full_memory():
    # white accelerometer noise, a restart every 20 s: the first run backward reaches each
    # stretch's first sample with a full memory and the forward run starts from its state;
    # started from that one sample instead, the first second errs more than twice as much
    params = KalmanParams()
    rate, n, sigma = 100.0, 8000, 0.03
    dt, restart = np.full(n, 1.0 / rate), np.zeros(n, dtype=bool)
    restart[::2000] = True
    first_second = (np.arange(n) % 2000) < 100
    errors = []
    for seed in range(20):
        angle = 0.3 + np.random.default_rng(seed).normal(0.0, sigma, n)
        tilt = smoother.zero_phase_tilt(np.zeros((n, 3)), level(angle), dt, restart, params)
        errors.append(np.mean((tilt - 0.3)[first_second] ** 2))
    omega = np.logspace(-6.0, 4.0, 4001)
    gain = np.abs(path_response(params, omega / (2.0 * math.pi))) ** 2
    one_sided = (sigma ** 2 / rate) * np.trapezoid(gain * omega, np.log(omega)) / math.pi
    assert np.mean(errors) < 1.3 * one_sided


def test_smoothing_a_still_sensor_halves_the_forward_variance_and_covers_the_error():
    sim = still_sim()
    result = smooth(sim.t, sim.gyro, sim.accel, KalmanParams(gyro_bias=MODEL.gyro_bias[0]))
    mask = score_mask(sim.t, sim.truth)
    forward = rms_error_deg(result.forward, sim.truth, mask)
    smoothed = rms_error_deg(result.tilt, sim.truth, mask)
    # two passes with independent noise, equally weighted: variance / 2, RMS / √2
    assert 0.45 < smoothed / forward < 0.85
    assert within_two_sigma(result, sim.truth, mask) > 0.9


def test_the_backward_pass_integrates_each_step_with_its_own_rate():
    # +1 rad/s then −1 rad/s: a backward pass fed ω(k) for the step k+1 → k would sit
    # (ω(k) − ω(end))·dt = 2·dt rad off over the first half; the gyro is trusted (noisy accel)
    rate, n = 100.0, 400
    t = np.arange(n) / rate
    omega = np.where(t < 2.0, 1.0, -1.0)
    angle = np.concatenate([[0.0], np.cumsum(omega[1:] / rate)])
    gyro = np.column_stack([omega, np.zeros(n), np.zeros(n)])
    accel = 9.80665 * np.column_stack([np.zeros(n), np.sin(angle), np.cos(angle)])
    params = KalmanParams(accel_noise_density=5.0, gyro_full_scale=0.0,
                          rest_gyro_threshold=0.0)
    result = smooth(t, gyro, accel, params)
    first_half = t < 1.9
    error = wrap_angle(result.backward - angle)[first_half]
    assert np.max(np.abs(error)) < 0.1 * 2.0 / rate


def test_skipped_samples_are_nan_in_both_outputs_and_every_other_sample_is_estimated():
    sim = still_sim(seconds=20.0)
    t, gyro, accel = sim.t.copy(), sim.gyro.copy(), sim.accel.copy()
    gyro[100, 1] = np.nan
    accel[200] = np.inf
    t[300] = t[299]           # duplicate stamp
    t[400] = t[398]           # backwards stamp
    result = smooth(t, gyro, accel, KalmanParams())
    skipped = ~np.isfinite(TiltKalman.batch(t, gyro, accel, KalmanParams()))
    np.testing.assert_array_equal(np.flatnonzero(skipped), [100, 200, 300, 400])
    np.testing.assert_array_equal(np.isnan(result.tilt), skipped)
    np.testing.assert_array_equal(np.isnan(result.std), skipped)
    assert np.all(result.std[~skipped] > 0.0)
    assert np.all(np.isfinite(result.backward[~skipped]))


def test_the_forward_pass_is_the_causal_filter_to_the_last_bit_and_the_backward_follows_it():
    first, second = still_sim(seconds=10.0, angle=0.0), still_sim(seconds=5.0, angle=-1.0)
    t = np.concatenate([first.t, second.t + 20.0])
    gyro = np.concatenate([first.gyro, second.gyro])
    accel = np.concatenate([first.accel, second.accel])
    gyro[100, 1] = np.nan
    accel[200] = 0.0
    t[300] = t[299]           # duplicate stamp
    result = smooth(t, gyro, accel, KalmanParams())
    np.testing.assert_array_equal(result.forward, TiltKalman.batch(t, gyro, accel))
    # the backward pass estimates no sample the forward one skips
    assert not np.any(np.isfinite(result.backward) & np.isnan(result.forward))


def test_a_pass_that_never_rested_gives_way_to_one_that_did():
    # still, then swaying to the end: only the forward pass measures the gyro bias at rest;
    # the backward one learns it from the motion, weighted down by the gyro's scale error
    session = Session('rest then sway', (Hold('flat', 10.0),
                                         Sway('sway', 40.0, 0.8, 0.2, 2.0),
                                         Sway('sway', 20.0, 0.8, 0.23, 2.0)))
    sim = simulate(session, 100.0, SensorModel(accel_offset_counts=(0.0, 0.0, 0.0)))
    result = smooth(sim.t, sim.gyro, sim.accel, KalmanParams())
    late = sim.t > 30.0
    errors = {name: rms_error_deg(values, sim.truth, late) for name, values in (
        ('smoothed', result.tilt), ('forward', result.forward),
        ('backward', result.backward),
        ('mean', wrap_angle(result.forward + 0.5 * wrap_angle(result.backward
                                                              - result.forward))))}
    assert errors['backward'] > 1.5 * errors['forward']
    # both passes share the sway's accelerometer error: the smoother follows the forward one
    assert errors['smoothed'] < 0.9 * errors['mean']
    assert errors['smoothed'] < 1.1 * errors['forward']


def test_a_pass_that_has_just_started_gives_its_bias_way_to_the_one_that_has_learned_it():
    # swinging from the first sample to the last, never at rest, a noisy accelerometer: each
    # pass learns the bias from motion and is far off at its start; the bias of the other
    # pass, which has learned it by then, carries both ends
    rate, n = 100.0, 6000
    t = np.arange(n) / rate
    phase = 2.0 * math.pi * 0.3 * t + 0.7
    angle = 0.5 * np.sin(phase)
    gyro = np.column_stack([0.5 * 2.0 * math.pi * 0.3 * np.cos(phase), np.zeros(n), np.zeros(n)])
    accel = level(angle) + np.random.default_rng(3).normal(0.0, 0.5, (n, 3))
    result = smooth(t, gyro, accel, KalmanParams())
    start, end = t < 3.0, t > t[-1] - 3.0
    assert (rms_error_deg(result.tilt, angle, start)
            < 0.2 * rms_error_deg(result.forward, angle, start))
    assert (rms_error_deg(result.tilt, angle, end)
            < 0.3 * rms_error_deg(result.backward, angle, end))
    mask = score_mask(t, angle)
    assert rms_error_deg(result.tilt, angle, mask) < 0.7 * rms_error_deg(result.forward, angle,
                                                                         mask)


def test_a_gap_is_not_smoothed_across():
    first, second = still_sim(seconds=10.0, angle=0.0), still_sim(seconds=10.0, angle=-1.0)
    t = np.concatenate([first.t, second.t + 20.0])
    gyro = np.concatenate([first.gyro, second.gyro])
    accel = np.concatenate([first.accel, second.accel])
    truth = np.concatenate([first.truth, second.truth])
    result = smooth(t, gyro, accel, KalmanParams(gyro_bias=MODEL.gyro_bias[0]))
    estimated = np.isfinite(result.tilt)
    # each pass skips the sample that meets the gap and restarts after it; one pass is left
    assert np.count_nonzero(~estimated) == 1
    error = np.abs(wrap_angle(result.tilt - truth))[estimated]
    assert np.max(error) < math.radians(1.0)
    n = len(first.t)
    assert np.all(np.isfinite(result.backward[:n - 1]))
    assert np.isfinite(result.tilt[n - 1])   # the forward pass alone, with its variance


def test_a_fixed_sample_time_ignores_the_stamps():
    sim = still_sim(rate=25.0, seconds=20.0)
    params = KalmanParams(sample_time=0.04)
    good = smooth(sim.t, sim.gyro, sim.accel, params)
    jittered = smooth(sim.t + np.random.default_rng(2).normal(0.0, 0.01, len(sim.t)),
                      sim.gyro, sim.accel, params)
    np.testing.assert_allclose(jittered.tilt, good.tilt, atol=1e-12)
    np.testing.assert_allclose(jittered.std, good.std, atol=1e-12)


def test_a_clipped_gyro_stretch_is_carried_by_the_pass_that_has_not_crossed_it():
    sim = simulate(Session('clip', (Hold('flat', 8.0), Move('fast', 0.3, -1.5),
                                    Hold('down', 8.0))), 100.0, MODEL)
    result = smooth(sim.t, sim.gyro, sim.accel, CALIBRATED)
    assert np.any(np.abs(sim.gyro[:, 0]) >= 0.99 * CALIBRATED.gyro_full_scale)
    after = (sim.t > 8.4) & (sim.t < 12.0)
    forward = rms_error_deg(result.forward, sim.truth, after)
    assert forward > 2.0
    assert rms_error_deg(result.tilt, sim.truth, after) < 0.2 * forward
    mask = score_mask(sim.t, sim.truth)
    assert (rms_error_deg(result.tilt, sim.truth, mask)
            < 0.5 * rms_error_deg(result.forward, sim.truth, mask))


def test_inside_a_clipped_run_the_angle_is_the_bridge_between_its_ends():
    sim = simulate(Session('clip', (Hold('flat', 4.0), Move('fast', 0.3, -1.5),
                                    Hold('down', 4.0))), 100.0, MODEL)
    result = smooth(sim.t, sim.gyro, sim.accel, CALIBRATED)
    clipped = np.abs(sim.gyro[:, 0]) >= 0.999 * CALIBRATED.gyro_full_scale
    run = np.flatnonzero(clipped)
    assert len(run) > 5 and np.all(np.diff(run) == 1)   # one run of clipped rates
    before, inside, after = run[0] - 1, run[:-1], run[-1]
    # the angle follows the rate read (the same clipped rate, less a bias that does not
    # change over 0.3 s) plus one constant share per step of the angle it missed
    steps = np.diff(result.tilt[before:after + 1]) - sim.gyro[before + 1:after + 1, 0] * 0.01
    assert np.ptp(steps) < 1e-6 and abs(steps.mean()) > 1e-3
    assert np.all(result.std[inside] > max(result.std[before], result.std[after]))
    # the passes miss 40-55° of the turn there (the rate is 2.15x full scale); the bridge
    # misses what its ends still carry of it
    worst = [np.max(np.abs(wrap_angle(x[inside] - sim.truth[inside])))
             for x in (result.tilt, result.forward, result.backward)]
    assert worst[0] < math.radians(15.0) and min(worst[1:]) > 3.0 * worst[0]


def spin_session() -> Session:
    """Turn 6 rad in 1.6 s (peak 7.0 rad/s, 1.6× full scale): clipped over 4.3 rad."""
    return Session('spin', (Hold('flat', 4.0), Move('spin', 1.6, 6.0), Hold('over', 4.0)))


def test_a_clipped_turn_past_half_a_revolution_keeps_the_direction_the_gyro_read():
    sim = simulate(spin_session(), 100.0, MODEL)
    result = smooth(sim.t, sim.gyro, sim.accel, CALIBRATED)
    run = np.flatnonzero(np.abs(sim.gyro[:, 0]) >= 0.999 * CALIBRATED.gyro_full_scale)
    turn = sim.truth[run[-1]] - sim.truth[run[0] - 1]   # the truth is not wrapped here
    assert turn > math.pi
    error = np.abs(wrap_angle(result.tilt[run] - sim.truth[run]))
    assert np.max(error) < math.radians(30.0)
    assert np.mean(error < 2.0 * result.std[run]) > 0.9


def test_a_clipped_run_that_reaches_the_end_is_carried_by_the_rate_from_before_it():
    sim = simulate(spin_session(), 100.0, MODEL)
    run = np.flatnonzero(np.abs(sim.gyro[:, 0]) >= 0.999 * CALIBRATED.gyro_full_scale)
    end = run[len(run) // 2] + 1   # the recording stops half way through the clipped run
    t, gyro, accel, truth = sim.t[:end], sim.gyro[:end], sim.accel[:end], sim.truth[:end]
    result = smooth(t, gyro, accel, CALIBRATED)
    tail = run[run < end]
    # no turn the wrong way round, nor the accelerometer's one reading at the end: off by
    # no more than the error where the run starts plus the angle the clipped rates missed
    missed = np.cumsum((np.abs(np.gradient(truth, t)) - CALIBRATED.gyro_full_scale)[tail]
                       * 0.01)
    start = abs(wrap_angle(result.tilt[tail[0] - 1] - truth[tail[0] - 1]))
    error = np.abs(wrap_angle(result.tilt[tail] - truth[tail]))
    assert np.all(error < start + missed + math.radians(1.0))
    assert np.all(np.diff(result.std[tail]) > 0.0)   # what is not known grows to the end


def swinging(gyro_scale, seconds=120.0, rate=100.0):
    """Return t, gyro, accel, angle: ±80° swings about x, the gyro reading gyro_scale·ω."""
    t = np.arange(int(seconds * rate)) / rate
    angle = math.radians(80.0) * np.sin(2.0 * math.pi * 0.1 * t)
    omega = np.gradient(angle, t)
    gyro = np.column_stack([gyro_scale * omega, np.zeros(len(t)), np.zeros(len(t))])
    accel = 9.80665 * np.column_stack([np.zeros(len(t)), np.sin(angle), np.cos(angle)])
    return t, gyro, accel, angle


def test_sigma_holds_the_angle_scale_the_gyro_and_the_accelerometer_disagree_on():
    late = slice(6000, None)
    t, gyro, accel, angle = swinging(1.02)
    disagreeing = smooth(t, gyro, accel, KalmanParams())
    # m ≈ 1/1.02 − 1: which sensor is right is not known, so σ ≥ |m·θ|
    assert np.all(disagreeing.std[late] >= 0.019 * np.abs(disagreeing.tilt[late]))
    t, gyro, accel, angle = swinging(1.0)
    agreeing = smooth(t, gyro, accel, KalmanParams())
    assert np.median(agreeing.std[late]) < 0.1 * np.median(disagreeing.std[late])


def test_the_lab_session_is_smoothed_better_than_the_causal_filter():
    sim = simulate(lab_session(), 100.0)
    result = smooth(sim.t, sim.gyro, sim.accel, CALIBRATED)
    mask = score_mask(sim.t, sim.truth)
    assert (rms_error_deg(result.tilt, sim.truth, mask)
            < 0.5 * rms_error_deg(result.forward, sim.truth, mask))


def test_a_model_without_gyro_noise_or_bias_walk_still_smooths():
    sim = still_sim(seconds=10.0)
    params = KalmanParams(gyro_noise_density=0.0, gyro_bias_walk=0.0,
                          gyro_bias=MODEL.gyro_bias[0])
    result = smooth(sim.t, sim.gyro, sim.accel, params)
    assert np.all(np.isfinite(result.tilt)) and np.all(result.std > 0.0)
    assert rms_error_deg(result.tilt, sim.truth, score_mask(sim.t, sim.truth)) < 0.1


def test_empty_and_unusable_input_give_nan_without_an_error():
    empty = smooth(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
    assert empty.tilt.shape == (0,) and empty.std.shape == (0,)
    nothing = smooth(np.arange(5.0), np.full((5, 3), np.nan), np.ones((5, 3)))
    assert np.all(np.isnan(nothing.tilt)) and np.all(np.isnan(nothing.std))
    one = smooth(np.zeros(1), np.zeros((1, 3)), np.array([[0.0, 0.0, 9.8]]))
    assert one.tilt[0] == pytest.approx(0.0) and np.isnan(one.std[0])   # no step: no noise
    fixed = smooth(np.zeros(1), np.zeros((1, 3)), np.array([[0.0, 0.0, 9.8]]),
                   KalmanParams(sample_time=0.04))
    assert fixed.tilt[0] == pytest.approx(0.0) and fixed.std[0] > 0.0


def shared_recordings() -> list:
    """Return one pytest param per shared recording."""
    paths = find_recordings(DATA) if DATA.is_dir() else []
    return [pytest.param(path, id=path.stem) for path in paths]


CLIPPED_TRIALS = ('08_undisturbed_fast_rotation_with_breaks_A',
                  '16_undisturbed_fast_translation_B', '21_undisturbed_fast_combined',
                  '24_disturbed_tapping_A', '28_disturbed_stationary_magnet_A')


@pytest.mark.parametrize('stem', CLIPPED_TRIALS)
def test_a_gyro_clipped_in_bursts_under_a_disturbed_accelerometer_smooths_better_than_causal(
        stem):
    path = DATA / 'broad' / f'{stem}.csv'
    if not path.is_file():
        pytest.skip(f'{path} not found (the shared data sit beside the checkout)')
    rec = load_recording(path)
    gyro = np.clip(rec.gyro, -7.4, 7.4)   # the held-out stick IMU's level
    assert np.any(np.abs(rec.gyro) > 7.4)
    params = KalmanParams(gyro_full_scale=0.0)   # found from the data, as on a foreign IMU
    result = smooth(rec.t, gyro, rec.accel, params)
    causal = TiltKalman.batch(rec.t, gyro, rec.accel, params)
    assert score(rec, result.tilt) < score(rec, causal)


@pytest.mark.parametrize('path', shared_recordings())
def test_on_every_shared_recording_the_smoother_beats_its_forward_pass(path):
    params = KalmanParams(gyro_full_scale=0.0)   # foreign IMUs: no MinSeg clipping level
    rec = load_recording(path)
    result = smooth(rec.t, rec.gyro, rec.accel, params)
    causal = TiltKalman.batch(rec.t, rec.gyro, rec.accel, params)   # what tilt/kalman gives
    assert score(rec, result.tilt) < score(rec, causal), rec.name


def test_flat_runs_entered_by_a_leap_give_the_level_and_a_swings_rounded_tops_none():
    rate, n = 100.0, 4000
    t = np.arange(n) / rate
    swing = 4.0 * np.cos(2.0 * math.pi * t)   # every peak alike, 40 of them
    params = KalmanParams(gyro_full_scale=0.0)
    gyro = np.column_stack([swing, np.zeros(n), np.zeros(n)])
    assert smoother.recording_clip_level(gyro, params).gyro_full_scale == 0.0
    clipped = np.clip(1.5 * swing, -5.1, 5.0)
    at_level = clipped >= 5.0
    clipped[at_level] *= 1.0 - 1e-3 * np.random.default_rng(2).random(at_level.sum())
    gyro = np.column_stack([clipped, np.zeros(n), np.zeros(n)])
    found = smoother.recording_clip_level(gyro, params)
    # the lower side's level serves both sides of every axis: the passes test |ω|
    assert found.gyro_full_scale * SATURATION_FRACTION == pytest.approx(
        5.0 * (1.0 - kernel.CLIP_TOLERANCE), rel=2e-3)


def test_calibrated_clipped_readings_that_wander_past_the_first_peak_give_the_kernels_level():
    # five leap-entered flat runs between 4.99 and 5.02 rad/s: the kernel's peak is the first
    # 5.00 (5.02 is within 0.5 % of it), and so is the smoother's
    n = 500
    reading = np.zeros(n)
    runs = [[5.00, 4.990, 4.995], [4.995, 5.000, 4.990], [5.02, 5.01, 5.00],
            [4.99, 5.00, 4.995], [5.00, 4.995, 4.990]]
    for k, run in enumerate(runs):
        reading[40 * k + 10:40 * k + 13] = run
    gyro = np.column_stack([reading, np.zeros(n), np.zeros(n)])
    f = TiltKalman(KalmanParams(gyro_full_scale=0.0))
    for sample in zip(np.arange(n) / 100.0, gyro, np.tile([0.0, 0.0, 9.81], (n, 1))):
        f.update(*sample)
    assert f._state[kernel.CLIP_LEVEL] == pytest.approx(5.0 * (1.0 - kernel.CLIP_TOLERANCE))
    assert smoother._side_clip_level(reading) == f._state[kernel.CLIP_LEVEL]


def test_a_stream_back_at_another_rate_after_a_gap_loses_no_samples_in_the_smoother():
    # 10 s at 100 Hz, a gap both passes restart after, 10 s at 50 Hz: the causal filter's
    # usual step starts afresh there, so no 20 ms step counts as one that lost samples
    t = np.r_[np.arange(1000) * 0.01, 11.0 + np.arange(500) * 0.02]
    gyro = np.zeros((len(t), 3))
    gyro[:, 0] = 3.0 * np.sin(math.pi * t) + (-1.0) ** np.arange(len(t))
    seed, _, dt = smoother._stretches(t, KalmanParams())
    assert seed[1000]
    missed = np.empty(len(t))
    kernel.unread_turns(gyro, dt, seed, missed)
    assert np.all(missed == 0.0)
    t[1200:] += 0.04   # two samples lost at 50 Hz: now that step is
    seed, _, dt = smoother._stretches(t, KalmanParams())
    kernel.unread_turns(gyro, dt, seed, missed)
    assert np.flatnonzero(missed).tolist() == [1200]


def test_a_fixed_step_of_seconds_is_smoothed_with_the_bias_loop_stable():
    # the causal filter's test, smoothed: the accelerometer path's own bias gain is bounded
    # as the filter's (without it 91° at 8 s steps and NaN at 10 s)
    n = 200
    for sample_time in (8.0, 10.0):
        t = np.arange(n) * sample_time
        angle = 0.8 * np.sin(2 * math.pi * t / 300.0)
        rate = 0.8 * 2 * math.pi / 300.0 * np.cos(2 * math.pi * t / 300.0)
        gyro = np.column_stack([rate + 0.01, np.zeros(n), np.zeros(n)])
        params = KalmanParams(sample_time=sample_time, scale_correlation_time=0.0,
                              accel_lowpass_time=0.0, rest_gyro_threshold=0.0)
        result = smooth(t, gyro, level(angle), params)
        assert np.max(np.abs(result.tilt - angle)) < math.radians(1.0)


def test_the_clipping_level_is_found_over_the_whole_recording_for_both_passes():
    rate, n = 100.0, 2000
    t = np.arange(n) / rate
    omega = 2.0 * np.sin(2.0 * math.pi * 0.5 * t)
    omega[500:503] = 3.0             # three equal readings at an early peak: no clipping
    omega[1500:1503] = 4.0           # the recording's largest |ω|, never three in a row
    omega[1501] = 3.9
    params = KalmanParams(gyro_full_scale=0.0)
    found = smoother.recording_clip_level(np.column_stack([omega, omega, omega]), params)
    assert found.gyro_full_scale == 0.0 and not found.gyro_clip_detection
    omega[1500:1504] = 4.0           # now it reads its largest |ω| four times in a row
    gyro = np.column_stack([np.zeros(n), omega, np.zeros(n)])
    found = smoother.recording_clip_level(gyro, params)
    level = 4.0 * (1.0 - kernel.CLIP_TOLERANCE)   # 0.5 % below the peak: clipped from there
    assert found.gyro_full_scale * SATURATION_FRACTION == pytest.approx(level, rel=1e-12)
    assert found.gyro_full_scale * SATURATION_FRACTION <= level
    assert not found.gyro_clip_detection
    # a configured full scale, or no detection asked for, is left as it is
    assert smoother.recording_clip_level(gyro, KalmanParams()) == KalmanParams()
    manual = KalmanParams(gyro_full_scale=0.0, gyro_clip_detection=False)
    assert smoother.recording_clip_level(gyro, manual) == manual


def test_a_reversed_pass_does_not_find_a_clipping_level_the_recording_does_not_have():
    # the gyro's fastest stretch comes first; near the end, three equal readings at a rate
    # below it: read backwards, causally, that is the largest |ω| so far, a clipping level
    rate, n = 100.0, 3000
    t = np.arange(n) / rate
    omega = np.where(t < 10.0, 3.0 * np.sin(2.0 * math.pi * 0.3 * t), 0.0)
    omega[2500:2503] = 2.5
    omega[2503:2506] = -2.5
    angle = np.concatenate([[0.0], np.cumsum(omega[1:] / rate)])
    gyro = np.column_stack([omega, np.zeros(n), np.zeros(n)])
    accel = 9.80665 * np.column_stack([np.zeros(n), np.sin(angle), np.cos(angle)])
    accel[:, 1] += 3.0 * np.sin(2.0 * math.pi * 1.3 * t)   # shaking: the gyro is worth more
    params = KalmanParams(gyro_full_scale=0.0)
    reverse = slice(None, None, -1)
    causal_backward = TiltKalman.batch(-t[reverse], -np.roll(gyro, -1, axis=0)[reverse],
                                       accel[reverse], params)[reverse]
    result = smooth(t, gyro, accel, params)
    np.testing.assert_array_equal(result.forward, TiltKalman.batch(t, gyro, accel, params))
    after = (t > 10.0) & (t < 25.0)   # after the false level, in the reversed pass's time
    causal = rms_error_deg(causal_backward, angle, after)
    assert rms_error_deg(result.backward, angle, after) < 0.5 * causal


PLAIN_PYTHON = """
import sys
sys.modules['numba'] = None          # as if numba were not installed
import numpy as np
from minseg_tilt.core.compiled import COMPILED
from minseg_tilt.core.smoother import smooth
data = np.load(sys.argv[1])
result = smooth(data['t'], data['gyro'], data['accel'])
np.savez(sys.argv[2], tilt=result.tilt, std=result.std, compiled=COMPILED)
"""


def test_without_numba_the_smoother_gives_the_same_numbers(tmp_path):
    import subprocess
    import sys
    sim = simulate(Session('sway', (Hold('flat', 3.0), Sway('sway', 8.0, 0.5, 0.4, 1.0))),
                   100.0, MODEL)
    np.savez(tmp_path / 'in.npz', t=sim.t, gyro=sim.gyro, accel=sim.accel)
    subprocess.run([sys.executable, '-c', PLAIN_PYTHON, str(tmp_path / 'in.npz'),
                    str(tmp_path / 'out.npz')], check=True, cwd=Path(__file__).parents[1])
    out = np.load(tmp_path / 'out.npz')
    assert not out['compiled']
    result = smooth(sim.t, sim.gyro, sim.accel)
    np.testing.assert_allclose(out['tilt'], result.tilt, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out['std'], result.std, rtol=0, atol=1e-12)


def test_the_turn_a_gap_left_unread_is_worked_off_in_both_directions():
    # as the causal filter's test: five samples lost at rest, the 2 rad/s turn starting
    # 25 ms before the next; the backward direction would carry the 0.07 rad the rate read
    # after the gap over-turns into the rest before it
    rate, turn = 100.0, 2.0
    t = np.r_[np.arange(300), np.arange(305, 600)] / rate
    start = 3.025
    angle = turn * np.clip(t - start, 0.0, 0.5)
    gyro = np.zeros((len(t), 3))
    gyro[:, 0] = np.where((t > start) & (t < start + 0.5), turn, 0.0)
    result = smooth(t, gyro, level(angle), KalmanParams(scale_correlation_time=0.0))
    jump = turn * (0.06 - 0.025)
    around = (t > 2.0) & (t < 6.0)
    assert np.sqrt(np.mean((result.tilt - angle)[around] ** 2)) < 0.2 * jump
