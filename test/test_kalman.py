"""Tests of the tilt Kalman filter and the complementary filter with options."""

import copy
import dataclasses
import math
from pathlib import Path

from minseg_tilt.core import kalman_kernel as kernel
from minseg_tilt.core.estimators import ComplementaryFilter, EstimatorParams
from minseg_tilt.core.kalman import coefficients, initial_state, KalmanParams, TiltKalman
from minseg_tilt.core.kalman_kernel import gains
from minseg_tilt.core.recordings import find_recordings, load_recording
from minseg_tilt.core.recursion import linear_recursion
import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[2] / 'shared' / 'data'
G = 9.80665


def still(n=4000, rate=200.0, angle=-0.5, bias=(0.02, -0.01, 0.005), noise=0.05, seed=1):
    """Return t, gyro, accel of a still sensor tilted by angle about x with a gyro bias."""
    t = np.arange(n) / rate
    accel = np.tile([0.0, G * math.sin(angle), G * math.cos(angle)], (n, 1))
    accel += np.random.default_rng(seed).normal(0.0, noise, (n, 3))
    gyro = np.zeros((n, 3)) + bias
    return t, gyro, accel


def per_sample(cls, params, t, gyro, accel):
    f = cls(params)
    out = [f.update(tk, g, a) for tk, g, a in zip(t, gyro, accel)]
    return f, np.array([np.nan if v is None else v for v in out])


def test_linear_recursion_equals_the_loop():
    rng = np.random.default_rng(3)
    m, c = rng.normal(0, 0.5, (50, 4, 4)), rng.normal(0, 1, (50, 4))
    x = [c[0]]
    for k in range(1, 50):
        x.append(m[k] @ x[-1] + c[k])
    np.testing.assert_allclose(linear_recursion(m, c), np.array(x), rtol=1e-12, atol=1e-12)


def test_still_sensor_learns_the_whole_bias_at_rest_and_holds_the_tilt():
    t, gyro, accel = still()
    angle, bias = TiltKalman.batch_states(t, gyro, accel)
    assert angle[-1] == pytest.approx(-0.5, abs=math.radians(0.2))
    np.testing.assert_allclose(bias[-1], [0.02, -0.01, 0.005], atol=1e-3)


def test_without_rest_detection_the_bias_along_gravity_is_not_learned():
    t, gyro, accel = still()
    params = KalmanParams(rest_gyro_threshold=0.0, gyro_bias=0.02)
    angle, bias = TiltKalman.batch_states(t, gyro, accel, params)
    assert angle[-1] == pytest.approx(-0.5, abs=math.radians(0.2))
    up = np.array([0.0, math.sin(-0.5), math.cos(-0.5)])
    true = np.array([0.02, -0.01, 0.005])
    horizontal = true - true.dot(up) * up   # the part along gravity is unobservable
    np.testing.assert_allclose(bias[-1], horizontal, atol=1.5e-3)


def test_a_slow_steady_turn_is_not_taken_for_a_bias():
    t, gyro, accel = still(angle=0.0, bias=(0.0, 0.0, 0.0))
    gyro[:, 2] = math.radians(3.0)               # turning about the vertical at 3 °/s
    _, bias = TiltKalman.batch_states(t, gyro, accel)
    assert abs(bias[-1, 2]) < math.radians(0.1)


def swinging_with_scale_error(rest_s, swing_s, rate=200.0, bias=0.01, scale=1.03):
    """
    Return t, gyro, accel: rest_s of rest, then swinging about x at up to 3 rad/s.

    The gyro reads scale·ω + bias: a scale-factor error of 3 % that reads like a bias
    whenever the sensor turns.
    """
    t = np.arange(int((rest_s + swing_s) * rate)) / rate
    moving = t >= rest_s
    omega = np.where(moving, 3.0 * np.sin(2.0 * (t - rest_s)), 0.0)
    angle = np.cumsum(omega) / rate
    gyro = np.zeros((len(t), 3))
    gyro[:, 0] = scale * omega + bias
    accel = np.column_stack([np.zeros(len(t)), G * np.sin(angle), G * np.cos(angle)])
    return t, gyro, accel, angle


def test_after_a_rest_fast_turns_with_a_scale_error_do_not_unlearn_the_bias():
    t, gyro, accel, _ = swinging_with_scale_error(rest_s=5.0, swing_s=40.0)
    _, bias = TiltKalman.batch_states(t, gyro, accel)
    _, always = TiltKalman.batch_states(t, gyro, accel, KalmanParams(gyro_scale_error=0.0))
    swinging = t > 5.0
    error = np.max(np.abs(bias[swinging, 0] - 0.01))
    assert error < math.radians(0.05)
    assert np.max(np.abs(always[swinging, 0] - 0.01)) > 4 * error


def test_without_a_rest_the_bias_is_learned_from_motion_and_the_prefilter_follows_it():
    t, gyro, accel, angle = swinging_with_scale_error(rest_s=0.0, swing_s=300.0, scale=1.0,
                                                      bias=0.02)
    late = t > 250.0
    lag = KalmanParams().accel_lowpass_time * 0.02   # the pre-filter's lag T_f·b_x, rad
    errors = {}
    # the lag model T_f·b_x holds for the pre-filter alone (a learned scale absorbs part of it)
    for follow, params in ((0.0, KalmanParams(bias_follow_time=0.0, scale_correlation_time=0.0)),
                           (KalmanParams().bias_follow_time, KalmanParams())):
        estimate, bias = TiltKalman.batch_states(t, gyro, accel, params)
        assert abs(bias[-1, 0] - 0.02) < math.radians(0.1)
        errors[follow] = np.max(np.abs(np.angle(np.exp(1j * (estimate[late] - angle[late])))))
    assert 0.8 * lag < errors[0.0] < 1.1 * lag     # a pre-filter turning with b_r = 0
    assert errors[KalmanParams().bias_follow_time] < 0.2 * lag


def test_a_sensor_that_never_rests_stays_stable_through_twenty_minutes_of_sweeps():
    # the Song trials' motion: ±90° triangle sweeps about x at 50 °/s, no rest. A pre-filter
    # that turned with the learned y and z biases too made their loop unstable: b_z ran off
    # (on the simulated sweep 0.29° RMS in the first five minutes, 4.4° in the last five)
    rate, amp, fs = math.radians(50.0), math.radians(90.0), 100.0
    t = np.arange(int(20 * 60 * fs)) / fs
    phase = (t % (4 * amp / rate)) * rate / (4 * amp)
    angle = amp * np.where(phase < 0.5, 4 * phase - 1, 3 - 4 * phase)
    rng = np.random.default_rng(1)
    gyro = np.c_[np.gradient(angle, t), np.zeros((len(t), 2))] + rng.normal(0, 0.005, (len(t), 3))
    accel = G * np.c_[np.zeros_like(t), np.sin(angle), np.cos(angle)]
    accel += rng.normal(0, 0.05, accel.shape)
    estimate, bias = TiltKalman.batch_states(t, gyro, accel, KalmanParams(gyro_full_scale=0.0))
    error = np.angle(np.exp(1j * (estimate - angle)))
    quarter = len(t) // 4

    def rms(values):
        return np.sqrt(np.mean(values ** 2))
    assert rms(error[-quarter:]) < 1.2 * rms(error[quarter:2 * quarter])
    assert np.max(np.abs(bias[-quarter:, 1:])) < math.radians(0.5)


def test_a_gyro_scale_error_is_learned_from_the_accelerometer_while_the_sensor_tilts():
    t, gyro, accel, angle = swinging_with_scale_error(rest_s=5.0, swing_s=120.0, scale=1.02)
    learning = TiltKalman(KalmanParams(gyro_full_scale=0.0))
    estimate = np.array([learning.update(*sample) for sample in zip(t, gyro, accel)])
    fixed = TiltKalman.batch(t, gyro, accel,
                             KalmanParams(gyro_full_scale=0.0, scale_correlation_time=0.0))
    # the gyro reads 1.02·ω: the rate is (1 + m)·(what it reads), m = 1/1.02 − 1
    assert learning.gyro_scale == pytest.approx(1.0 / 1.02 - 1.0, abs=1e-3)
    late = t > 100.0

    def rms(values):
        return np.sqrt(np.mean(np.angle(np.exp(1j * (values[late] - angle[late]))) ** 2))
    assert rms(estimate) < 0.2 * rms(fixed)


@pytest.mark.parametrize('turn_axis', [None, 2])
def test_a_still_sensor_or_one_turning_about_the_vertical_learns_no_scale(turn_axis):
    t, gyro, accel = still(n=12000, angle=0.0)   # 60 s: past the wait of bias_follow_time
    if turn_axis is not None:
        gyro[:, turn_axis] += 1.0               # 1 rad/s about the vertical: no tilt change
    f = TiltKalman(KalmanParams(gyro_full_scale=0.0))
    for sample in zip(t, gyro, accel):
        f.update(*sample)
    # before the first rest measures it, the bias turns the filter a little: under 0.1 %
    assert abs(f.gyro_scale) < 1e-3


def test_the_scale_sensitivity_is_the_finite_difference_of_the_estimate():
    # J = ∂u/∂m as the kernel carries it; without the bias terms (no bias learned, no rest)
    # it is the exact derivative, which the kernel's J leaves them out of (and the
    # accelerometer gains, learned in a frame the scale turns too)
    t, gyro, accel, _ = swinging_with_scale_error(rest_s=1.0, swing_s=20.0, bias=0.0)
    params = KalmanParams(gyro_full_scale=0.0, scale_correlation_time=0.0, gyro_bias_walk=0.0,
                          gyro_bias_sigma=0.0, bias_follow_time=0.0, rest_gyro_threshold=0.0,
                          accel_gain_error=0.0)
    c = coefficients(params)
    base, moved = initial_state(params), initial_state(params)
    moved[kernel.SCALE] = 1e-6
    errors = []
    for k in range(len(t)):
        dt = 0.0 if k == 0 else t[k] - t[k - 1]
        for x in (base, moved):
            kernel.step(x, c, k > 0, dt, *gyro[k], *accel[k])
        sensitivity = base[kernel.J_U:kernel.J_U + 3]
        difference = (moved[kernel.U:kernel.U + 3] - base[kernel.U:kernel.U + 3]) / 1e-6
        errors.append(np.max(np.abs(difference - sensitivity)))
    assert np.max(errors) < 1e-3


def test_before_any_rest_a_steady_turn_does_not_teach_the_bias_as_a_scale():
    # 60 s at 0.3 rad/s with a 0.02 rad/s bias and no rest, then swings: at a constant rate
    # a scale and a bias read alike, so m waits for the bias to be learned from motion
    rate = 100.0
    t = np.arange(int(120 * rate)) / rate
    omega = np.where(t < 60.0, 0.3, 1.5 * np.sin(t - 60.0))
    angle = np.cumsum(omega) / rate
    gyro = np.column_stack([omega + 0.02, np.zeros(len(t)), np.zeros(len(t))])
    accel = np.column_stack([np.zeros(len(t)), G * np.sin(angle), G * np.cos(angle)])
    estimate = TiltKalman.batch(t, gyro, accel, KalmanParams(gyro_full_scale=0.0))
    swinging = t >= 60.0
    error = np.angle(np.exp(1j * (estimate[swinging] - angle[swinging])))
    assert math.degrees(np.sqrt(np.mean(error ** 2))) < 1.0


def test_after_a_clipped_turn_the_scale_is_learned_again():
    rate = 100.0
    t = np.arange(int(200 * rate)) / rate
    omega = np.where((t > 5.0) & (t < 5.3), math.radians(350.0),
                     np.where(t > 10.0, 3.0 * np.sin(2.0 * (t - 10.0)), 0.0))
    angle = np.cumsum(omega) / rate
    gyro = np.column_stack([np.clip(1.02 * omega, -4.3633, 4.3633), np.zeros(len(t)),
                            np.zeros(len(t))])
    accel = np.column_stack([np.zeros(len(t)), G * np.sin(angle), G * np.cos(angle)])
    for params in (KalmanParams(), KalmanParams(gyro_full_scale=0.0)):   # known, or found
        f = TiltKalman(params)
        for sample in zip(t, gyro, accel):
            f.update(*sample)
        assert f.gyro_scale == pytest.approx(1.0 / 1.02 - 1.0, abs=2e-3)


def test_with_no_bias_follow_time_the_scale_waits_for_a_rest():
    params = KalmanParams(gyro_full_scale=0.0, bias_follow_time=0.0)
    for rest_s, learned in ((0.0, False), (5.0, True)):
        t, gyro, accel, _ = swinging_with_scale_error(rest_s=rest_s, swing_s=60.0, bias=0.0,
                                                      scale=1.02)
        f = TiltKalman(params)
        for sample in zip(t, gyro, accel):
            f.update(*sample)
        assert (f.gyro_scale != 0.0) == learned


def test_a_scale_prior_however_wide_never_turns_the_gyro_backwards():
    t, gyro, accel, _ = swinging_with_scale_error(rest_s=5.0, swing_s=30.0, scale=-1.0)
    f = TiltKalman(KalmanParams(gyro_full_scale=0.0, gyro_scale_error=1.0))
    for sample in zip(t, gyro, accel):
        f.update(*sample)
    assert f.gyro_scale >= -0.5


def test_the_learned_scale_stays_within_three_times_the_datasheet_tolerance():
    t, gyro, accel, _ = swinging_with_scale_error(rest_s=5.0, swing_s=60.0, scale=1.2)
    f = TiltKalman(KalmanParams(gyro_full_scale=0.0))
    for sample in zip(t, gyro, accel):
        f.update(*sample)
    assert f.gyro_scale == pytest.approx(-3.0 * KalmanParams().gyro_scale_error)


def test_a_live_change_of_the_scale_prior_or_time_learns_the_scale_anew():
    t, gyro, accel, _ = swinging_with_scale_error(rest_s=5.0, swing_s=60.0, scale=1.02)
    f = TiltKalman(KalmanParams(gyro_full_scale=0.0, gyro_scale_error=0.0))
    half = len(t) // 2
    for sample in zip(t[:half], gyro[:half], accel[:half]):
        f.update(*sample)
    assert f.gyro_scale == 0.0
    f.params = KalmanParams(gyro_full_scale=0.0)            # the prior now allows a scale
    for sample in zip(t[half:], gyro[half:], accel[half:]):
        f.update(*sample)
    assert f.gyro_scale == pytest.approx(1.0 / 1.02 - 1.0, abs=1e-3)
    f.params = KalmanParams(gyro_full_scale=0.0, scale_correlation_time=0.0)   # off
    assert f.gyro_scale == 0.0


def test_a_clip_found_after_a_live_retune_restores_the_new_start_not_the_old_scale():
    t, gyro, accel, _ = swinging_with_scale_error(rest_s=5.0, swing_s=60.0, scale=1.02)
    f = TiltKalman(KalmanParams(gyro_full_scale=0.0))
    for sample in zip(t, gyro, accel):
        f.update(*sample)
    learned = f.gyro_scale
    assert learned < -0.015
    last, dt = t[-1], t[1] - t[0]
    peak = (5.0, 0.0, 0.0)               # a new largest rate: m is snapshot there
    f.update(last + dt, peak, accel[-1])
    f.params = KalmanParams(gyro_full_scale=0.0, scale_correlation_time=0.0)   # off
    for k in range(2, 6):                # the same rate three times more: a clip is found
        f.update(last + k * dt, peak, accel[-1])
    assert f.gyro_scale == 0.0


def test_without_a_scale_error_prior_or_correlation_time_nothing_is_learned():
    t, gyro, accel, _ = swinging_with_scale_error(rest_s=5.0, swing_s=30.0, scale=1.02)
    for params in (KalmanParams(gyro_scale_error=0.0), KalmanParams(scale_correlation_time=0.0)):
        f = TiltKalman(params)
        for sample in zip(t, gyro, accel):
            f.update(*sample)
        assert f.gyro_scale == 0.0


def test_batch_equals_per_sample_through_rest_motion_and_a_gap():
    t, gyro, accel = still(n=3000)
    moving = (t > 6.0) & (t < 9.0)
    gyro[moving, 0] += 0.5 * np.sin(3.0 * t[moving])
    accel[moving, 1] += 2.0 * np.sin(7.0 * t[moving])
    t = t.copy()
    t[2000:] += 1.0                              # a gap: restart, the rest bias is kept
    f, loop = per_sample(TiltKalman, KalmanParams(), t, gyro, accel)
    batch, bias = TiltKalman.batch_states(t, gyro, accel)
    np.testing.assert_allclose(loop, batch, rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.gyro_bias, bias[-1], atol=1e-12)
    assert abs(bias[1100, 0] - 0.02) < 2e-3      # learned in the first rest, before the motion


def test_batch_equals_per_sample_with_gaps_skips_and_saturation():
    t, gyro, accel = still(n=1500)
    gyro[:, 0] += 3.0 * np.sin(t)              # rotating about x
    gyro[200:205, 0] = math.radians(250.0)      # clipped at the full scale
    t = t.copy()
    t[300] = t[299]                             # duplicate stamp
    t[600:] += 2.0                              # a gap: restart
    accel[700] = np.nan                         # non-finite
    accel[800] = 0.0                            # no direction
    params = KalmanParams(gyro_bias=0.01)
    f, loop = per_sample(TiltKalman, params, t, gyro, accel)
    batch, bias = TiltKalman.batch_states(t, gyro, accel, params)
    np.testing.assert_allclose(loop, batch, rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.gyro_bias, bias[-1], atol=1e-12)
    assert (f.skipped.nonpositive_dt, f.skipped.gap, f.skipped.nonfinite,
            f.skipped.zero_accel) == (1, 1, 1, 1)
    assert np.isnan(batch[[300, 600, 700, 800]]).all()


def test_tilt_follows_through_upside_down():
    n, rate = 2000, 100.0
    t = np.arange(n) / rate
    angle = 0.9 * t              # 0.9 rad/s about x, several turns
    gyro = np.column_stack([np.full(n, 0.9), np.zeros(n), np.zeros(n)])
    accel = np.column_stack([np.zeros(n), G * np.sin(angle), G * np.cos(angle)])
    estimate = TiltKalman.batch(t, gyro, accel, KalmanParams())
    error = np.angle(np.exp(1j * (estimate - angle)))
    assert np.max(np.abs(error)) < 1e-3


def test_prefilter_rejects_a_vibration_without_lagging_the_rotation():
    n, rate = 6000, 200.0
    t = np.arange(n) / rate
    angle = 0.4 * np.sin(0.5 * t)                # a slow swing about x
    gyro = np.column_stack([0.2 * np.cos(0.5 * t), np.zeros(n), np.zeros(n)])
    accel = np.column_stack([np.zeros(n), G * np.sin(angle), G * np.cos(angle)])
    accel[:, 1:] += 2.0 * np.sin(2 * math.pi * 3.0 * t)[:, None]    # 3 Hz shaking, 2 m/s²

    def rms(params):
        error = TiltKalman.batch(t, gyro, accel, params)[1000:] - angle[1000:]
        return math.sqrt(np.mean(error ** 2))

    with_prefilter, without = rms(KalmanParams()), rms(KalmanParams(accel_lowpass_time=0.0))
    assert with_prefilter < 0.5 * without
    assert with_prefilter < math.radians(0.1)


def clipped_turn(full_scale=math.radians(250.0), n=600, rate=100.0, start=1.0):
    """Return t, gyro, accel, angle: a 350 °/s turn of 0.3 s from start (s), clipped."""
    t = np.arange(n) / rate
    true_rate = np.where((t > start) & (t < start + 0.3), math.radians(350.0), 0.0)
    angle = np.cumsum(true_rate) / rate
    clipped = np.clip(true_rate, -full_scale, full_scale)
    gyro = np.column_stack([clipped, np.zeros(n), np.zeros(n)])
    accel = np.column_stack([np.zeros(n), G * np.sin(angle), G * np.cos(angle)])
    return t, gyro, accel, angle


def rms_after(t, estimate, angle, start, stop):
    error = np.angle(np.exp(1j * (estimate - angle)))[(t > start) & (t < stop)]
    return math.sqrt(np.mean(error ** 2))


def test_after_a_clipped_turn_the_accelerometer_is_trusted_until_the_angle_is_back():
    t, gyro, accel, angle = clipped_turn()
    # the scale is not learned here: a filter blind to the clip would take it for a scale
    # error (the next test)
    fixed = KalmanParams(scale_correlation_time=0.0)
    known = TiltKalman.batch(t, gyro, accel, fixed)
    ignored = TiltKalman.batch(t, gyro, accel, dataclasses.replace(
        fixed, gyro_full_scale=0.0, gyro_clip_detection=False))
    assert rms_after(t, known, angle, 1.3, 3.0) < 0.2 * rms_after(t, ignored, angle, 1.3, 3.0)


def test_the_turn_a_gap_left_unread_is_worked_off_by_the_accelerometer():
    # at rest for 3 s, then five samples are lost and the turn at 2 rad/s starts 25 ms
    # before the next: the rate read there, integrated over the whole 60 ms step, turns the
    # filter by 0.12 rad where the sensor turned 0.05
    rate, turn = 100.0, 2.0
    t = np.r_[np.arange(300), np.arange(305, 500)] / rate
    start = 3.025
    true_rate = np.where((t > start) & (t < start + 0.5), turn, 0.0)
    angle = turn * np.clip(t - start, 0.0, 0.5)
    gyro = np.column_stack([true_rate, np.zeros(len(t)), np.zeros(len(t))])
    accel = np.column_stack([np.zeros(len(t)), G * np.sin(angle), G * np.cos(angle)])
    estimate = TiltKalman.batch(t, gyro, accel, KalmanParams(scale_correlation_time=0.0))
    jump = turn * (0.06 - 0.025)
    # the rate changed by 2 rad/s across a step 50 ms longer than usual: an angle of up to
    # 2·0.05/2 rad is not known, and the accelerometer is trusted until it is worked off
    assert rms_after(t, estimate, angle, start + 0.7, 5.0) < 0.2 * jump


def rippling(t):
    """Return gyro, accel of a sensor turning at 3 rad/s with a 1 rad/s ripple every sample."""
    gyro = np.zeros((len(t), 3))
    gyro[:, 0] = 3.0 * np.sin(2 * math.pi * 0.5 * t) + 1.0 * (-1.0) ** np.arange(len(t))
    angle = np.cumsum(np.r_[0.0, gyro[1:, 0] * np.diff(t)])
    return gyro, np.column_stack([np.zeros(len(t)), G * np.sin(angle), G * np.cos(angle)])


def unknown_angle(f, t, gyro, accel, retune=None):
    """Return P_c (rad²) after each sample; retune = (k, params) sets the params at sample k."""
    out = []
    for k, sample in enumerate(zip(t, gyro, accel)):
        if retune is not None and k == retune[0]:
            f.params = retune[1]
        f.update(*sample)
        out.append(f._state[kernel.CLIP_VAR])
    return np.array(out)


def test_stamps_that_jitter_by_a_millisecond_lose_no_samples():
    # 100 Hz stamps rounded to the millisecond with ±1 ms of jitter, a rate that ripples by
    # 2 rad/s between samples: no step is taken for one that lost samples
    rng = np.random.default_rng(4)
    n = 3000
    t = np.round(np.arange(n) * 0.01 + rng.uniform(-0.001, 0.001, n), 3)
    t[0] = 0.0
    gyro, accel = rippling(t)
    params = KalmanParams(scale_correlation_time=0.0)
    assert max(unknown_angle(TiltKalman(params), t, gyro, accel)) == 0.0
    t[1500:] += 0.02                  # two samples lost: now one step is
    unknown = unknown_angle(TiltKalman(params), t, gyro, accel)
    assert max(unknown[:1500]) == 0.0 and unknown[1500] > 0.0


def test_a_stream_back_at_another_rate_or_retuned_to_another_step_loses_no_samples():
    params = KalmanParams(scale_correlation_time=0.0)
    # 10 s at 100 Hz, a gap the filter restarts after, 10 s at 50 Hz
    t = np.r_[np.arange(1000) * 0.01, 11.0 + np.arange(500) * 0.02]
    gyro, accel = rippling(t)
    assert max(unknown_angle(TiltKalman(params), t, gyro, accel)) == 0.0
    # 25 Hz stamps integrated with a fixed sample_time of 10 ms, then with the stamps' steps
    t = np.arange(1000) * 0.04
    gyro, accel = rippling(t)
    fixed = dataclasses.replace(params, sample_time=0.01)
    unknown = unknown_angle(TiltKalman(fixed), t, gyro, accel, retune=(500, params))
    assert max(unknown) == 0.0


def test_a_seed_after_a_gap_forgets_the_angle_a_clip_before_it_left_unknown():
    t, gyro, accel, _ = clipped_turn(n=130, start=0.95)
    # a gap of 2 s, then 3 s still at a new tilt: the seed knows nothing of the turn before
    t = np.r_[t, 3.3 + np.arange(300) / 100.0]
    gyro = np.r_[gyro, np.zeros((300, 3))]
    accel = np.r_[accel, np.tile([0.0, G * math.sin(0.3), G * math.cos(0.3)], (300, 1))]
    f = TiltKalman(KalmanParams())
    for sample in zip(t[:130], gyro[:130], accel[:130]):
        f.update(*sample)
    assert f._state[kernel.CLIP_VAR] > 0.0
    assert f.update(t[130], gyro[130], accel[130]) is None   # held: it may be a glitch
    f.update(t[131], gyro[131], accel[131])                  # the seed
    assert f._state[kernel.CLIP_VAR] == 0.0


@pytest.mark.parametrize('sample_time', [8.0, 10.0])
def test_a_fixed_step_of_seconds_keeps_the_angle_and_bias_loop_stable(sample_time):
    # a slow sway with a 0.01 rad/s bias, one sample every 8 or 10 s: k₂·dt² alone would
    # be 3.2 or 5, beyond the loop's stability, and the bias ran off to 50–116 rad/s
    n = 200
    t = np.arange(n) * sample_time
    angle = 0.8 * np.sin(2 * math.pi * t / 300.0)
    rate = 0.8 * 2 * math.pi / 300.0 * np.cos(2 * math.pi * t / 300.0)
    gyro = np.column_stack([rate + 0.01, np.zeros(n), np.zeros(n)])
    accel = np.column_stack([np.zeros(n), G * np.sin(angle), G * np.cos(angle)])
    params = KalmanParams(sample_time=sample_time, scale_correlation_time=0.0,
                          accel_lowpass_time=0.0, rest_gyro_threshold=0.0)
    estimate, bias = TiltKalman.batch_states(t, gyro, accel, params)
    assert np.max(np.abs(estimate - angle)) < math.radians(1.0)
    assert np.max(np.abs(bias[:, 0])) < 0.05


def test_the_bias_gain_is_the_continuous_one_at_usual_rates_and_bounded_at_long_steps():
    # weighted down by a disturbance, the growing-memory gains are left as they are
    disturbed = coefficients(KalmanParams(accel_disturbance_time=0.1))
    n, power = 10.0, 1.0
    noise = KalmanParams().accel_noise_density ** 2
    weight = noise / (noise + 0.1 * (power - noise / 0.01))
    assert gains(0.01, power, False, n, 1.0, disturbed)[1] == pytest.approx(
        weight * 6.0 / (n * (n + 1.0) * 0.01), rel=1e-12)
    c = coefficients(KalmanParams())
    k2 = math.sqrt(KalmanParams().gyro_bias_walk ** 2
                   / (KalmanParams().accel_noise_density / G) ** 2)
    assert gains(0.01, 0.0, False, 1e9, 1.0, c)[1] == pytest.approx(k2 * 0.01, rel=1e-12)
    angle, bias, _ = gains(8.0, 0.0, False, 1e9, 1.0, c)
    # the bias gain a discrete steady state pairs with the angle gain (Kalata 1984)
    assert bias * 8.0 == pytest.approx(2 * (2 - angle) - 4 * math.sqrt(1 - angle), rel=1e-12)
    assert bias * 8.0 < 4.0 - 2.0 * angle < k2 * 8.0 ** 2   # stable where k₂·dt² is not


def test_a_clipped_turn_teaches_no_gyro_scale():
    # the turn at 3 s, once a rest has measured the bias (before it m would not learn)
    t, gyro, accel, _ = clipped_turn(n=900, start=3.0)
    for params in (KalmanParams(), KalmanParams(gyro_full_scale=0.0)):   # known, or found
        f = TiltKalman(params)
        for sample in zip(t, gyro, accel):
            f.update(*sample)
        # what the recovery from the clip leaves: under a tenth of the datasheet's tolerance
        assert abs(f.gyro_scale) < 0.1 * KalmanParams().gyro_scale_error
    blind = TiltKalman(KalmanParams(gyro_full_scale=0.0, gyro_clip_detection=False))
    for sample in zip(t, gyro, accel):
        blind.update(*sample)
    # the turn it missed, read as a scale error beyond the datasheet's tolerance
    assert blind.gyro_scale > KalmanParams().gyro_scale_error


def test_an_unknown_full_scale_is_found_from_the_clipped_readings():
    t, gyro, accel, angle = clipped_turn(full_scale=math.radians(300.0))
    fixed = KalmanParams(gyro_full_scale=0.0, scale_correlation_time=0.0)   # as above
    found = TiltKalman.batch(t, gyro, accel, fixed)
    known = TiltKalman.batch(t, gyro, accel, dataclasses.replace(
        fixed, gyro_full_scale=math.radians(300.0)))
    ignored = TiltKalman.batch(t, gyro, accel, dataclasses.replace(
        fixed, gyro_clip_detection=False))
    assert rms_after(t, found, angle, 1.3, 3.0) < 0.2 * rms_after(t, ignored, angle, 1.3, 3.0)
    assert rms_after(t, found, angle, 1.3, 3.0) < 1.5 * rms_after(t, known, angle, 1.3, 3.0)


def flicks(rate=100.0, levels=(5.0, 5.1), n_flicks=12, peak=9.0, seed=3):
    """
    Return t, gyro, accel, angle: tilt flicks out and back, peaks of 9 rad/s, gyro clipped.

    The calibrated gyro clips at +levels[0] and −levels[1] rad/s, its clipped readings
    wandering by 0.1 % (the calibration mixes the other axes into them).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(rate * (2.0 + 1.5 * n_flicks))) / rate
    true_rate = np.zeros(len(t))
    width = 1.0 / 8.0   # s: each half flick, a half sine of this length
    for k in range(n_flicks):
        for start, sign in ((2.0 + 1.5 * k, 1.0), (2.0 + 1.5 * k + 0.6, -1.0)):
            inside = (t >= start) & (t < start + width)
            true_rate[inside] = sign * peak * np.sin(math.pi * (t[inside] - start) / width)
    angle = np.cumsum(true_rate) / rate
    up, down = levels
    read = np.clip(true_rate, -down, up)
    at_level = (read >= up) | (read <= -down)
    read[at_level] *= 1.0 - 1e-3 * rng.random(at_level.sum())
    gyro = np.column_stack([read + 1e-4 * rng.standard_normal(len(t)) * ~at_level,
                            np.zeros(len(t)), np.zeros(len(t))])
    accel = np.column_stack([np.zeros(len(t)), G * np.sin(angle), G * np.cos(angle)])
    return t, gyro, accel, angle


def test_a_calibrated_gyro_clipping_at_a_level_of_each_side_is_found_from_its_flat_runs():
    # the clipped readings are never equal twice (no run of three equal readings), and the
    # two sides clip 2 % apart: each side's level is found from its flat runs at its peak
    t, gyro, accel, angle = flicks()
    fixed = KalmanParams(gyro_full_scale=0.0, scale_correlation_time=0.0)
    found = TiltKalman(fixed)
    estimate = np.array([found.update(*sample) for sample in zip(t, gyro, accel)])
    levels = found._state[kernel.CLIP_LEVEL:kernel.CLIP_LEVEL + 2]
    np.testing.assert_allclose(levels, [5.0, 5.1], rtol=2 * kernel.CLIP_TOLERANCE)
    ignored = TiltKalman.batch(t, gyro, accel, dataclasses.replace(
        fixed, gyro_clip_detection=False))
    # the first five flicks teach the levels; from then on each clip is worked off
    assert rms_after(t, estimate, angle, 12.0, t[-1]) < 0.5 * rms_after(
        t, ignored, angle, 12.0, t[-1])


def test_flat_runs_below_any_full_scale_leave_the_scale_snapshot_free():
    # a steady 1 rad/s, entered by a leap, is a flat run, but no gyro clips there: the
    # snapshot a later clip would restore is still taken at the next new peak (3.1 s)
    t, gyro = readings(400, [(10, flat(1.0)), (310, flat(5.0))])
    accel = np.tile([0.0, 0.0, G], (len(t), 1))
    f = TiltKalman(KalmanParams(gyro_full_scale=0.0))
    for sample in zip(t, gyro, accel):
        f.update(*sample)
    assert f._state[kernel.SAVED_AT] == pytest.approx(3.1)


def test_a_level_found_on_one_side_undoes_what_both_sides_clips_taught_the_scale():
    # every flick clips +x on the way out and −x on the way back: before the levels are
    # found, each clip read as the rate teaches m the turn it missed (blind, m runs to its
    # 3 σ_s bound); each side's level restores m from before its first flat run, and the
    # side found first passes that to the other's snapshot, taken after it
    t, gyro, accel, _ = flicks()
    learned = []
    for detection in (True, False):
        f = TiltKalman(KalmanParams(gyro_full_scale=0.0, gyro_clip_detection=detection))
        for sample in zip(t, gyro, accel):
            f.update(*sample)
        learned.append(f.gyro_scale)
    found, blind = learned
    assert blind == pytest.approx(3.0 * KalmanParams().gyro_scale_error)
    assert abs(found) < KalmanParams().gyro_scale_error


@pytest.mark.parametrize('rate', [100.0, 286.0])
def test_a_swing_that_comes_back_to_one_peak_rate_again_and_again_is_not_clipping(rate):
    # a machine's swing: ±4 rad/s at 1 Hz, every peak alike to far better than 0.5 %: their
    # rounded tops are entered gently, so no level is found
    t = np.arange(int(40 * rate)) / rate
    noise = np.random.default_rng(5).standard_normal(len(t)) * 1e-3
    omega = 4.0 * np.cos(2.0 * math.pi * t) + noise
    angle = 4.0 * np.sin(2.0 * math.pi * t) / (2.0 * math.pi)
    gyro = np.column_stack([omega, 0.5 * omega, np.zeros(len(t))])
    accel = np.column_stack([np.zeros(len(t)), G * np.sin(angle), G * np.cos(angle)])
    detecting = KalmanParams(gyro_full_scale=0.0)
    plain = dataclasses.replace(detecting, gyro_clip_detection=False)
    np.testing.assert_array_equal(TiltKalman.batch(t, gyro, accel, detecting),
                                  TiltKalman.batch(t, gyro, accel, plain))


def readings(n, runs):
    """Return t and gyro (n, 3): x reads 0 rad/s but for each (start, values) in runs."""
    omega = np.zeros(n)
    for start, values in runs:
        omega[start:start + len(values)] = values
    return np.arange(n) / 100.0, np.column_stack([omega, np.zeros(n), np.zeros(n)])


def flat(level):
    """Return a flat run at level (rad/s): three readings within 0.2 % of each other."""
    return level * np.array([0.999, 0.998, 0.9985])


CREEP = 3.0 * 1.003 ** np.arange(97)   # 3.0 → 4.0 rad/s by 0.3 % a sample


@pytest.mark.parametrize('case, runs, clips', [
    ('five flat runs entered by a leap', [(40 * k + 10, flat(5.0)) for k in range(5)], True),
    ('the first of them at the seed', [(40 * k, flat(5.0)) for k in range(5)], False),
    ('a peak that creeps up between them',
     [(40 * k + 10, flat(3.0)) for k in range(4)] + [(200, CREEP), (400, flat(4.0))], False),
    ('the largest reading once, a smaller one three times exactly',
     [(10, [5.0]), (50, [4.99, 4.99, 4.99])], False),
    ('the largest reading three times exactly', [(10, [4.0]), (50, [5.0, 5.0, 5.0])], True),
])
def test_a_side_clips_on_flat_runs_at_its_peak_or_its_largest_reading_repeated(
        case, runs, clips):
    t, gyro = readings(500, runs)
    accel = np.tile([0.0, 0.0, G], (len(t), 1))
    f = TiltKalman(KalmanParams(gyro_full_scale=0.0))
    for sample in zip(t, gyro, accel):
        f.update(*sample)
    level = f._state[kernel.CLIP_LEVEL]   # the +x side
    assert (level > 0.0) == clips, case
    assert not np.any(f._state[kernel.CLIP_LEVEL + 1:kernel.CLIP_LEVEL + kernel.SIDES])


def test_two_equal_peak_readings_or_a_slow_plateau_are_not_clipping():
    t, gyro, accel, _ = clipped_turn()
    plain = KalmanParams(gyro_full_scale=0.0, gyro_clip_detection=False)
    detecting = KalmanParams(gyro_full_scale=0.0)
    twice = gyro.copy()
    twice[100:131, 0] = np.linspace(0.0, 5.0, 31)
    twice[131, 0] = 5.0                           # the peak read twice only
    slow = gyro.copy()
    slow[100:131, 0] = math.radians(100.0)        # a steady 100 °/s: below any full scale
    for case in (twice, slow):
        np.testing.assert_array_equal(TiltKalman.batch(t, case, accel, detecting),
                                      TiltKalman.batch(t, case, accel, plain))


def test_parameters_out_of_range_are_refused():
    with pytest.raises(ValueError, match='accel_noise_density'):
        KalmanParams(accel_noise_density=0.0)
    with pytest.raises(ValueError, match='time_constant'):
        EstimatorParams(time_constant=-1.0)


@pytest.mark.parametrize('options', [
    EstimatorParams(time_constant=0.5),
    EstimatorParams(accel_gating=True, saturation=True),
    EstimatorParams(time_constant=2.0, accel_gating=True, saturation=True, max_gap=0.1),
])
def test_options_batch_equals_per_sample(options):
    t, gyro, accel = still(n=900)
    gyro[:, 0] += 4.0 * np.sin(2 * t)
    accel[:, 1] += 3.0 * np.sin(13 * t)
    t = t.copy()
    t[500:] += 1.0
    _, loop = per_sample(ComplementaryFilter, options, t, gyro, accel)
    np.testing.assert_allclose(loop, ComplementaryFilter.batch(t, gyro, accel, options),
                               rtol=0, atol=1e-12)


def test_time_constant_keeps_the_response_at_any_rate():
    steps = []
    for rate in (25.0, 400.0):
        t = np.arange(int(3 * rate)) / rate
        accel = np.tile([0.0, 0.0, G], (len(t), 1))
        accel[t >= 1.0] = [0.0, G * math.sin(0.2), G * math.cos(0.2)]
        out = ComplementaryFilter.batch(t, np.zeros((len(t), 3)), accel,
                                        EstimatorParams(time_constant=0.5))
        steps.append(np.interp(1.5, t, out))
    assert steps[0] == pytest.approx(steps[1], rel=0.05)


def test_recording_batch_equals_per_sample():
    paths = find_recordings(DATA)
    if not paths:
        pytest.skip('no shared recordings on this machine')
    rec = load_recording(paths[-1])
    k = slice(0, 3000)
    params = dataclasses.replace(KalmanParams(), gyro_full_scale=0.0)
    _, loop = per_sample(TiltKalman, params, rec.t[k], rec.gyro[k], rec.accel[k])
    np.testing.assert_allclose(loop, TiltKalman.batch(rec.t[k], rec.gyro[k], rec.accel[k], params),
                               rtol=0, atol=1e-12)


def test_accelerometer_weight_falls_with_the_unexplained_acceleration():
    c = coefficients(KalmanParams(accel_disturbance_time=0.1))
    noise_floor = KalmanParams().accel_noise_density ** 2 / 0.01
    g = [gains(0.01, power, False, 1e6, 1.0, c) for power in (noise_floor, 1.0, 100.0)]
    assert g[0][0] > g[1][0] > g[2][0]       # angle gain
    assert g[0][1] > g[1][1] > g[2][1]       # bias gain
    off = gains(0.01, 100.0, False, 1e6, 1.0, coefficients(KalmanParams()))
    assert off[0] == pytest.approx(g[0][0], rel=1e-12)


def test_growing_memory_gains_start_the_filter_and_hand_over_to_steady_state():
    p = KalmanParams()
    c = coefficients(p)
    for n in (2.0, 10.0):
        assert gains(0.01, 0.0, False, n, 1.0, c)[0] == pytest.approx(
            2 * (2 * n - 1) / (n * (n + 1)), rel=1e-12)
    assert gains(0.01, 0.0, False, 1e7, 1.0, c)[0] == pytest.approx(-math.expm1(-0.01 * math.sqrt(
        p.gyro_noise_density ** 2 / (p.accel_noise_density / p.gravity) ** 2
        + 2 * p.gyro_bias_walk / (p.accel_noise_density / p.gravity))))


def test_saturated_sample_gets_no_bias_gain():
    c = coefficients(KalmanParams())
    clipped, free = gains(0.01, 0.0, True, 1e6, 1.0, c), gains(0.01, 0.0, False, 1e6, 1.0, c)
    assert clipped[1] == 0.0 < free[1]
    assert clipped[0] == free[0]   # the missed angle is the clip uncertainty's (step)


def test_retuning_live_uses_only_the_new_tuning_from_the_next_sample():
    from minseg_tilt.core import kalman_kernel
    t, gyro, accel = still(n=600)
    gyro[:, 0] += 2.0 * np.sin(3.0 * t)
    accel[:, 1] += 3.0 * np.sin(11.0 * t)
    first, second = KalmanParams(), KalmanParams(accel_lowpass_time=0.2, gyro_bias_walk=1e-3)
    f = TiltKalman(first)
    for sample in zip(t[:300], gyro[:300], accel[:300]):
        f.update(*sample)
    fresh = TiltKalman(second)      # the same filter state, cache empty, the new tuning
    fresh._state = np.array(f._state, dtype=float)
    fresh._state[kalman_kernel.CACHE_DT] = fresh._state[kalman_kernel.CENTER] = 0.0
    fresh._timer = copy.deepcopy(f._timer)
    f.params = second
    out = [f.update(*sample) for sample in zip(t[300:], gyro[300:], accel[300:])]
    expected = [fresh.update(*sample) for sample in zip(t[300:], gyro[300:], accel[300:])]
    np.testing.assert_array_equal(out, expected)


def test_jittering_steps_are_expanded_about_the_last_exact_step_to_double_precision():
    from minseg_tilt.core import kalman_kernel as kk
    p = KalmanParams()
    c = coefficients(p)
    x = initial_state(p)
    kk._cache(x, c, 1e-3)                        # the expansion point
    for dt in (1e-3 + 2e-5, 1e-3 - 3e-5):       # stamps read from a µs clock jitter so
        kk._cache(x, c, dt)
        assert x[kk.CENTER] == 1e-3             # expanded, not recomputed
        k2 = math.sqrt(p.gyro_bias_walk ** 2 / (p.accel_noise_density / p.gravity) ** 2)
        k1 = math.sqrt(p.gyro_noise_density ** 2 / (p.accel_noise_density / p.gravity) ** 2
                       + 2 * k2)
        exact = {kk.BETA_POWER: math.exp(-dt / p.disturbance_window),
                 kk.BETA_REST: math.exp(-dt / p.rest_filter_time),
                 kk.REST_FLOOR: -math.expm1(-dt * p.gyro_bias_walk / p.gyro_noise_density),
                 kk.K_LOWPASS: -math.expm1(-dt / p.accel_lowpass_time),
                 kk.STEADY_ANGLE: -math.expm1(-k1 * dt), kk.STEADY_BIAS: k2 * dt}
        for index, value in exact.items():
            assert x[index] == pytest.approx(value, rel=1e-14, abs=0.0)
    kk._cache(x, c, 2e-3)                        # far away: a new expansion point
    assert x[kk.CENTER] == 2e-3
    assert x[kk.BETA_REST] == math.exp(-2e-3 / p.rest_filter_time)


PLAIN_PYTHON = """
import sys
sys.modules['numba'] = None          # as if numba were not installed
import numpy as np
from minseg_tilt.core.compiled import COMPILED
from minseg_tilt.core.kalman import TiltKalman
data = np.load(sys.argv[1])
angle, bias = TiltKalman.batch_states(data['t'], data['gyro'], data['accel'])
np.savez(sys.argv[2], angle=angle, bias=bias, compiled=COMPILED)
"""


def test_without_numba_the_plain_python_kernel_gives_the_same_numbers(tmp_path):
    import subprocess
    import sys
    t, gyro, accel = still(n=2000)
    gyro[:, 0] += 1.5 * np.sin(2.0 * t)
    accel[:, 2] += 2.0 * np.sin(9.0 * t)
    np.savez(tmp_path / 'in.npz', t=t, gyro=gyro, accel=accel)
    subprocess.run([sys.executable, '-c', PLAIN_PYTHON, str(tmp_path / 'in.npz'),
                    str(tmp_path / 'out.npz')], check=True, cwd=Path(__file__).parents[1])
    out = np.load(tmp_path / 'out.npz')
    assert not out['compiled']
    angle, bias = TiltKalman.batch_states(t, gyro, accel)
    np.testing.assert_allclose(out['angle'], angle, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out['bias'], bias, rtol=0, atol=1e-12)


def test_options_filter_upside_down_with_spikes_stays_on_its_branch():
    n, rate = 3000, 200.0
    t = np.arange(n) / rate
    angle = math.pi - 0.01
    accel = np.tile([0.0, G * math.sin(angle), G * math.cos(angle)], (n, 1))
    accel += np.random.default_rng(5).normal(0.0, 0.3, (n, 3))
    accel[::97, 1] += 60.0 * np.sign(np.sin(np.arange(len(accel[::97]))))  # taps
    options = EstimatorParams(time_constant=1.0)
    estimate = ComplementaryFilter.batch(t, np.zeros((n, 3)), accel, options)
    _, loop = per_sample(ComplementaryFilter, options, t, np.zeros((n, 3)), accel)
    np.testing.assert_allclose(loop, estimate, rtol=0, atol=1e-12)
    error = np.angle(np.exp(1j * (estimate[400:] - angle)))
    assert np.max(np.abs(error)) < math.radians(5.0)
