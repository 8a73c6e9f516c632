"""Tests of the Kalman filter's accelerometer gains, learned from how |a| changes as it turns."""

import dataclasses
import math

from minseg_tilt.core.kalman import KalmanParams, TiltKalman
from minseg_tilt.core.smoother import smooth
import numpy as np
import pytest

G = 9.80665
PARAMS = KalmanParams(gyro_full_scale=0.0)


def sweeping(gains=(1.0, 1.0, 1.0), seconds=300.0, period=8.0, rate=100.0, seed=4):
    """
    Return t, gyro, accel, angle: ±80° sweeps about x, each accelerometer axis read × gains.

    The Song rig's motion (a slow sweep, 8 s a period) with the MPU-6050's datasheet noise.
    """
    t = np.arange(int(seconds * rate)) / rate
    angle = math.radians(80.0) * np.sin(2.0 * math.pi * t / period)
    rng = np.random.default_rng(seed)
    gyro = np.column_stack([np.gradient(angle, t), np.zeros((len(t), 2))])
    gyro += rng.normal(0.0, 1e-3, gyro.shape)
    accel = G * np.column_stack([np.zeros(len(t)), np.sin(angle), np.cos(angle)])
    accel = accel * gains + rng.normal(0.0, 0.04, accel.shape)
    return t, gyro, accel, angle


def learned(params, t, gyro, accel):
    """Return the filter after the samples, and its tilt estimates (rad)."""
    f = TiltKalman(params)
    estimate = [f.update(*sample) for sample in zip(t, gyro, accel)]
    return f, np.array(estimate, dtype=float)


def rms_deg(estimate, angle, keep):
    return math.degrees(np.sqrt(np.mean(np.angle(np.exp(1j * (estimate - angle)))[keep] ** 2)))


def test_a_gain_mismatch_between_the_tilt_axes_is_learned_and_the_tilt_error_falls():
    # a_y read 3 % short against a_z: the accelerometer's angle is then short by up to 0.86°
    t, gyro, accel, angle = sweeping(gains=(1.0, 0.97, 1.0))
    f, estimate = learned(PARAMS, t, gyro, accel)
    _, fixed = learned(dataclasses.replace(PARAMS, accel_gain_error=0.0), t, gyro, accel)
    dx, dy, dz = f.accel_gain
    # read as (1 + δ)·a: the ratio of y to z is put right; x never left zero, nothing is learned
    assert (1.0 + dy) / (1.0 + dz) == pytest.approx(1.0 / 0.97, abs=0.006)
    assert abs(dx) < 1e-4
    late = t > 200.0
    assert rms_deg(estimate, angle, late) < 0.6 * rms_deg(fixed, angle, late)


def test_gains_that_agree_leave_the_tilt_as_it_was():
    t, gyro, accel, angle = sweeping()
    f, estimate = learned(PARAMS, t, gyro, accel)
    _, fixed = learned(dataclasses.replace(PARAMS, accel_gain_error=0.0), t, gyro, accel)
    assert max(abs(d) for d in f.accel_gain) < 2e-3
    late = t > 200.0
    assert abs(rms_deg(estimate, angle, late) - rms_deg(fixed, angle, late)) < 0.02


def test_the_learned_gains_stay_within_three_times_their_prior():
    # a_y read 20 % short (a gain error of 25 %), learned fast (a disturbance of 1 s): the
    # gain stops at 3 × 3 %
    fast = dataclasses.replace(PARAMS, scale_correlation_time=1.0)
    t, gyro, accel, _ = sweeping(gains=(1.0, 0.8, 1.0), seconds=120.0)
    f, _ = learned(fast, t, gyro, accel)
    assert f.accel_gain[1] == pytest.approx(3.0 * fast.accel_gain_error)


@pytest.mark.parametrize('off', [{'accel_gain_error': 0.0}, {'scale_correlation_time': 0.0}])
def test_without_a_gain_prior_or_a_correlation_time_no_gain_is_learned(off):
    t, gyro, accel, _ = sweeping(gains=(1.0, 0.97, 1.0), seconds=30.0)
    f, _ = learned(dataclasses.replace(PARAMS, **off), t, gyro, accel)
    assert f.accel_gain == (0.0, 0.0, 0.0)


def test_a_live_change_of_the_gain_prior_learns_the_gains_anew_and_other_changes_keep_them():
    t, gyro, accel, _ = sweeping(gains=(1.0, 0.97, 1.0), seconds=60.0)
    f, _ = learned(PARAMS, t, gyro, accel)
    kept = f.accel_gain
    assert kept[1] - kept[2] > 0.01   # a_y read short: its gain is raised
    f.params = dataclasses.replace(PARAMS, drift_noise_factor=3.0)
    assert f.accel_gain == kept
    f.params = dataclasses.replace(PARAMS, accel_gain_error=0.05)
    assert f.accel_gain == (0.0, 0.0, 0.0)


def test_a_gain_error_outside_its_range_is_refused():
    with pytest.raises(ValueError, match='accel_gain_error'):
        KalmanParams(accel_gain_error=0.5)


def test_batch_and_per_sample_learn_the_same_gains_to_the_last_bit():
    t, gyro, accel, _ = sweeping(gains=(1.0, 0.97, 1.0), seconds=30.0)
    _, per_sample = learned(PARAMS, t, gyro, accel)
    np.testing.assert_array_equal(TiltKalman.batch(t, gyro, accel, PARAMS), per_sample)


def test_the_smoother_reads_the_accelerometer_with_the_gains_its_passes_learned():
    t, gyro, accel, angle = sweeping(gains=(1.0, 0.97, 1.0), period=16.0)
    off = dataclasses.replace(PARAMS, accel_gain_error=0.0)
    late = t > 200.0
    learning = rms_deg(smooth(t, gyro, accel, PARAMS).tilt, angle, late)
    fixed = rms_deg(smooth(t, gyro, accel, off).tilt, angle, late)
    right = rms_deg(smooth(t, gyro, accel / (1.0, 0.97, 1.0), off).tilt, angle, late)
    assert learning - right < 0.1 * (fixed - right)
