"""The Kalman filter's accelerometer gains, learned from the size of the averaged force."""

import dataclasses
import math

from minseg_tilt.core import kalman_kernel as kernel
from minseg_tilt.core.kalman import KalmanParams, TiltKalman
from minseg_tilt.core.smoother import smooth
import numpy as np
import pytest

G = 9.80665
RATE = 100.0   # Hz
# a foreign IMU: no MinSeg clipping level
PARAMS = KalmanParams(gyro_full_scale=0.0)


def swinging(seconds: float, gains=(1.0, 1.0, 1.0), translation: float = 0.0, seed: int = 2):
    """
    Return t, gyro, accel, angle of a sensor swinging about x by ±1 rad every 16 s.

    The accelerometer reads each axis times ``gains`` (plus white noise); ``translation``
    (m/s²) is the size of a bounded back-and-forth motion along the world's y and z (sums
    of sines, as a hand moves), which adds to the specific force in the world frame.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * RATE)) / RATE
    w = 2.0 * math.pi / 16.0
    angle = np.sin(w * t)
    gyro = np.zeros((len(t), 3))
    gyro[:, 0] = w * np.cos(w * t)
    world = np.zeros((len(t), 3))
    world[:, 2] = G
    for period in (0.9, 1.7, 3.1):
        for axis in (1, 2):
            phase = rng.uniform(0.0, 2.0 * math.pi)
            world[:, axis] += translation * np.sin(2.0 * math.pi * t / period + phase)
    # the sensor frame is the world turned by the angle about x: f_s = R(θ)ᵀ·f_w
    c, s = np.cos(angle), np.sin(angle)
    accel = np.column_stack([world[:, 0], c * world[:, 1] + s * world[:, 2],
                             -s * world[:, 1] + c * world[:, 2]])
    accel = accel * np.asarray(gains) + rng.normal(0.0, 0.02, accel.shape)
    return t, gyro, accel, angle


def learned(params: KalmanParams, t, gyro, accel) -> TiltKalman:
    f = TiltKalman(params)
    for sample in zip(t, gyro, accel):
        f.update(*sample)
    return f


def rms_deg(estimate, angle, after: float, t) -> float:
    late = t > after
    return math.degrees(float(np.sqrt(np.mean((estimate[late] - angle[late]) ** 2))))


def test_an_accelerometer_axis_that_reads_3_percent_short_is_learned_and_its_angle_corrected():
    t, gyro, accel, angle = swinging(600.0, gains=(1.0, 0.97, 1.0))
    f = learned(PARAMS, t, gyro, accel)
    # a is read as (1 + δ)·a: δ_y = 1/0.97 − 1, δ_z = 0
    assert f.accel_gains[1] == pytest.approx(1.0 / 0.97 - 1.0, abs=2e-3)
    assert f.accel_gains[2] == pytest.approx(0.0, abs=2e-3)
    with_gains = TiltKalman.batch(t, gyro, accel, PARAMS)
    without = TiltKalman.batch(t, gyro, accel, dataclasses.replace(PARAMS, accel_gain_error=0.0))
    assert rms_deg(with_gains, angle, 300.0, t) < 0.5 * rms_deg(without, angle, 300.0, t)


def test_a_hand_moving_the_sensor_back_and_forth_teaches_a_fifth_of_what_its_norm_says():
    # the translation raises the mean of |a|²/g² by 3 %, which a learner of the readings'
    # own size would take for gains of 1.5 %; averaged in the gyro-propagated frame over a
    # block, what is left of it is (Δv/(g·T))², and the block's spread of |a| counts it
    t, gyro, accel, _ = swinging(600.0, translation=1.0)
    raised = float(np.mean(np.sum(accel ** 2, axis=1)) / G ** 2 - 1.0)
    assert raised > 0.03
    f = learned(PARAMS, t, gyro, accel)
    assert max(abs(d) for d in f.accel_gains) < 0.2 * raised


def test_a_block_with_a_clipped_sample_teaches_nothing():
    t, gyro, accel, _ = swinging(120.0, gains=(1.0, 0.97, 1.0))
    gyro[::50, 0] = 5.0   # a clipped reading (at the full scale) in every half second
    f = learned(KalmanParams(gyro_full_scale=5.0), t, gyro, accel)
    assert f.accel_gains == (0.0, 0.0, 0.0)


def test_without_a_gain_tolerance_nothing_is_learned_and_a_live_change_learns_anew():
    t, gyro, accel, _ = swinging(300.0, gains=(1.0, 0.97, 1.0))
    off = learned(dataclasses.replace(PARAMS, accel_gain_error=0.0), t, gyro, accel)
    assert off.accel_gains == (0.0, 0.0, 0.0)
    f = learned(PARAMS, t, gyro, accel)
    assert f.accel_gains[1] > 0.02
    f.params = dataclasses.replace(PARAMS, accel_gain_error=0.05)
    assert f.accel_gains == (0.0, 0.0, 0.0)
    assert f._state[kernel.GAIN_VAR] == pytest.approx(0.05 ** 2)


def test_the_learned_gains_stay_within_three_times_the_tolerance():
    t, gyro, accel, _ = swinging(300.0, gains=(1.0, 0.75, 1.0))
    f = learned(PARAMS, t, gyro, accel)
    bound = 3.0 * PARAMS.accel_gain_error
    assert 0.9 * bound < f.accel_gains[1] <= bound


def test_the_smoother_applies_the_gains_its_passes_learned():
    t, gyro, accel, angle = swinging(600.0, gains=(1.0, 0.97, 1.0))
    learning = smooth(t, gyro, accel, PARAMS).tilt
    blind = smooth(t, gyro, accel, dataclasses.replace(PARAMS, accel_gain_error=0.0)).tilt
    assert rms_deg(learning, angle, 0.0, t) < 0.5 * rms_deg(blind, angle, 0.0, t)
