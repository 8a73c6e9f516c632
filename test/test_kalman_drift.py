"""The Kalman filter's drift check: a gyro that drifts from gravity is trusted less."""

import dataclasses
import math

from minseg_tilt.core import kalman_kernel as kernel
from minseg_tilt.core.kalman import KalmanParams, TiltKalman
import numpy as np
import pytest

G = 9.80665
RATE = 100.0   # Hz
# a foreign IMU: no MinSeg clipping level
PARAMS = KalmanParams(gyro_full_scale=0.0)


def swaying(seconds: float, rate_noise: float, disturbance: float, seed: int = 4):
    """
    Return t, gyro, accel, angle of a sensor swaying about x by ±0.5 rad every 10 s.

    The gyro x reads the rate plus white noise of density ``rate_noise`` (rad/s/√Hz): its
    integral is a random walk. The accelerometer reads gravity plus white noise and a
    bounded translation of ``disturbance`` (m/s²) along y and z, a sum of slow sines.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * RATE)) / RATE
    angle = 0.5 * np.sin(2.0 * math.pi * 0.1 * t)
    gyro = np.zeros((len(t), 3))
    gyro[:, 0] = 0.5 * 2.0 * math.pi * 0.1 * np.cos(2.0 * math.pi * 0.1 * t)
    gyro += rng.normal(0.0, rate_noise * math.sqrt(RATE), gyro.shape)
    accel = np.column_stack([np.zeros(len(t)), G * np.sin(angle), G * np.cos(angle)])
    accel += rng.normal(0.0, 0.05, accel.shape)
    for period in (2.0, 3.7, 6.1, 9.3):
        for axis in (1, 2):
            phase = rng.uniform(0.0, 2.0 * math.pi)
            accel[:, axis] += disturbance * np.sin(2.0 * math.pi * t / period + phase)
    return t, gyro, accel, angle


def factors(params: KalmanParams, t, gyro, accel) -> np.ndarray:
    """Return the gyro noise factor the gains use after each sample."""
    f = TiltKalman(params)
    out = np.empty(len(t))
    for i in range(len(t)):
        f.update(t[i], gyro[i], accel[i])
        out[i] = f._state[kernel.DRIFT_FACTOR]
    return out


def rms_deg(estimate, angle, t, after=70.0) -> float:
    late = t > after
    return math.degrees(math.sqrt(np.mean((estimate[late] - angle[late]) ** 2)))


def test_a_gyro_whose_frame_walks_away_from_gravity_is_trusted_less():
    t, gyro, accel, angle = swaying(240.0, rate_noise=0.02, disturbance=0.0)
    found = factors(PARAMS, t, gyro, accel)
    assert found[-1] == PARAMS.drift_noise_factor == 10.0
    checked = TiltKalman.batch(t, gyro, accel, PARAMS)
    datasheet = TiltKalman.batch(t, gyro, accel,
                                 dataclasses.replace(PARAMS, drift_noise_factor=1.0))
    assert rms_deg(checked, angle, t) < 0.75 * rms_deg(datasheet, angle, t)


def test_a_disturbance_that_comes_and_goes_keeps_the_datasheet_gyro_noise():
    t, gyro, accel, _ = swaying(240.0, rate_noise=PARAMS.gyro_noise_density,
                                disturbance=0.8)
    assert np.all(factors(PARAMS, t, gyro, accel) == 1.0)


def test_the_check_decides_only_after_the_long_lag_has_been_seen_for_its_own_span():
    t, gyro, accel, _ = swaying(120.0, rate_noise=0.02, disturbance=0.0)
    found = factors(PARAMS, t, gyro, accel)
    span = (kernel.DRIFT_LAG_LONG + kernel.DRIFT_LAG_LONG) * kernel.DRIFT_BLOCK
    assert np.all(found[t < span - 1.0] == 1.0)
    assert found[-1] == 10.0


def test_factor_one_turns_the_check_off():
    t, gyro, accel, _ = swaying(240.0, rate_noise=0.02, disturbance=0.0)
    off = dataclasses.replace(PARAMS, drift_noise_factor=1.0)
    assert np.all(factors(off, t, gyro, accel) == 1.0)


def test_a_gap_restarts_the_blocks_but_keeps_what_the_means_learned():
    t, gyro, accel, _ = swaying(120.0, rate_noise=0.02, disturbance=0.0)
    f = TiltKalman(PARAMS)
    for i in range(len(t)):
        f.update(t[i], gyro[i], accel[i])
    long_mean, blocks = f._state[kernel.DRIFT_LONG], f._state[kernel.DRIFT_BLOCKS]
    assert blocks > 100 and long_mean > 0.0
    resume = t[-1] + 2.0 * PARAMS.max_gap
    assert f.update(resume, gyro[-1], accel[-1]) is None   # a gap: the next sample seeds
    f.update(resume + 1.0 / RATE, gyro[-1], accel[-1])
    assert f._state[kernel.DRIFT_BLOCKS] == 0.0
    assert f._state[kernel.DRIFT_LONG] == long_mean
    assert f._state[kernel.DRIFT_FACTOR] == 10.0


@pytest.mark.parametrize('factor', [1.0, 30.0])
def test_a_retune_while_a_drift_is_found_takes_the_new_factor(factor):
    t, gyro, accel, _ = swaying(120.0, rate_noise=0.02, disturbance=0.0)
    f = TiltKalman(PARAMS)
    for i in range(len(t)):
        f.update(t[i], gyro[i], accel[i])
    assert f._state[kernel.DRIFT_FACTOR] == 10.0
    f.params = dataclasses.replace(PARAMS, drift_noise_factor=factor)
    f.update(t[-1] + 1.0 / RATE, gyro[-1], accel[-1])
    assert f._state[kernel.DRIFT_FACTOR] == factor
    gain = f._state[kernel.STEADY_ANGLE]
    r = (PARAMS.accel_noise_density / G) ** 2
    k2 = PARAMS.gyro_bias_walk / math.sqrt(r)
    k1 = math.sqrt((PARAMS.gyro_noise_density * factor) ** 2 / r + 2.0 * k2)
    assert gain == pytest.approx(-math.expm1(-k1 / RATE), rel=1e-9)


def test_the_factor_range_is_checked():
    with pytest.raises(ValueError, match='drift_noise_factor'):
        KalmanParams(drift_noise_factor=0.5)
