"""The lab's estimators in the pure core: equations, skips, batch = per-sample."""

import math

from minseg_tilt.core.estimators import (accel_lowpass, AccelTilt, ComplementaryFilter,
                                         EstimatorParams, gyro_highpass, GyroIntegrator,
                                         time_constant, wrap_angle)
from minseg_tilt.core.scaling import (accel_counts_per_m_s2, gyro_counts_per_rad_s,
                                      STANDARD_GRAVITY, temperature_celsius)
from minseg_tilt.core.timing import classify_steps, finite_samples, SampleTimer, Step
import numpy as np
import pytest
from scipy import signal

FLAT = (0.0, 0.0, 9.81)
STANDING = (0.0, -9.81, 0.0)


def run(estimator, t, gyro, accel):
    return [estimator.update(tk, g, a) for tk, g, a in zip(t, gyro, accel)]


@pytest.mark.parametrize('full_scale,counts_per_deg_s', [
    (250, 131.072), (500, 65.536), (1000, 32.768), (2000, 16.384)])
def test_gyro_scale_maps_full_scale_to_32768_counts(full_scale, counts_per_deg_s):
    assert gyro_counts_per_rad_s(full_scale) == pytest.approx(counts_per_deg_s * 180 / math.pi)


@pytest.mark.parametrize('full_scale,counts_per_g', [(2, 16384), (4, 8192), (8, 4096),
                                                     (16, 2048)])
def test_accel_scale_maps_full_scale_to_32768_counts(full_scale, counts_per_g):
    assert accel_counts_per_m_s2(full_scale) * STANDARD_GRAVITY == pytest.approx(counts_per_g)


@pytest.mark.parametrize('bad', [0, 300, 4000])
def test_unknown_full_scale_is_refused(bad):
    with pytest.raises(ValueError, match='full scale'):
        gyro_counts_per_rad_s(bad)
    with pytest.raises(ValueError, match='full scale'):
        accel_counts_per_m_s2(bad)


def test_temperature_follows_the_datasheet_formula():
    assert temperature_celsius(-1600) == pytest.approx(-1600 / 340 + 36.53)


def test_gyro_integral_is_euler_backward_and_never_uses_the_first_rate():
    # Lab Preparation 3 style: Ts = 1 s, θ(0) = 0, θ(k) = θ(k-1) + Ts·ω(k).
    omega = [5.0, 1.0, 2.0, 3.0, 3.5]
    gyro = [(w, 0, 0) for w in omega]
    estimator = GyroIntegrator(EstimatorParams(sample_time=1.0))
    assert run(estimator, range(5), gyro, [FLAT] * 5) == [0.0, 1.0, 3.0, 6.0, 9.5]


def test_gyro_bias_is_subtracted_before_integrating():
    estimator = GyroIntegrator(EstimatorParams(gyro_bias=0.25))
    out = run(estimator, [0.0, 0.04, 0.08], [(0.25, 0, 0), (1.25, 0, 0), (0.25, 0, 0)],
              [FLAT] * 3)
    assert out == pytest.approx([0.0, 0.04, 0.04])


@pytest.mark.parametrize('accel,expected', [
    (FLAT, 0.0), (STANDING, -math.pi / 2), ((0, -1.0, 1.0), -math.pi / 4),
    ((0.0, 9.81, 0.0), math.pi / 2)])
def test_accel_tilt_is_zero_flat_and_minus_half_pi_standing(accel, expected):
    assert AccelTilt().update(0.0, (0, 0, 0), accel) == pytest.approx(expected)


def test_accel_offsets_are_compensated():
    estimator = AccelTilt(EstimatorParams(accel_bias_y=0.5, accel_bias_z=-0.3))
    assert estimator.update(0.0, (0, 0, 0), (0.0, 0.5, 9.51)) == pytest.approx(0.0)


@pytest.mark.parametrize('accel,reason', [
    ((0.0, 0.0, 0.0), 'zero_accel'), ((math.nan, 0.0, 9.8), None),
    ((0.0, math.nan, 9.8), 'nonfinite'), ((0.0, 1.0, math.inf), 'nonfinite')])
def test_accel_without_direction_yields_no_angle_and_is_counted(accel, reason):
    estimator = AccelTilt()
    out = estimator.update(0.0, (0, 0, 0), accel)
    if reason is None:  # a_x is not used: the angle is still defined
        assert out == 0.0
    else:
        assert out is None
        assert getattr(estimator.skipped, reason) == 1


def test_complementary_filter_follows_eq_3_2_by_hand():
    alpha, ts = 0.9, 0.04
    estimator = ComplementaryFilter(EstimatorParams(alpha=alpha, sample_time=ts, gyro_bias=0.1))
    theta_a = [0.2, -0.1, 0.3]
    omega = [9.0, 1.1, -0.9]
    accel = [(0, 9.81 * math.sin(a), 9.81 * math.cos(a)) for a in theta_a]
    out = run(estimator, [0, 1, 2], [(w, 0, 0) for w in omega], accel)
    expected = [theta_a[0]]  # seeded from θa on the first sample
    for k in (1, 2):
        expected.append((1 - alpha) * theta_a[k]
                        + alpha * (expected[-1] + ts * (omega[k] - 0.1)))
    assert out == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize('alpha,expected', [(1.0, 'gyro'), (0.0, 'accel')])
def test_complementary_filter_extremes_are_the_gyro_and_the_accel(alpha, expected):
    rng = np.random.default_rng(1)
    t = np.arange(50) * 0.01
    gyro = rng.normal(0, 0.5, (50, 3))
    angle = np.cumsum(rng.normal(0, 0.02, 50))
    accel = np.column_stack([np.zeros(50), 9.81 * np.sin(angle), 9.81 * np.cos(angle)])
    out = ComplementaryFilter.batch(t, gyro, accel, EstimatorParams(alpha=alpha))
    if expected == 'gyro':
        reference = angle[0] + GyroIntegrator.batch(t, gyro, accel)
    else:
        reference = AccelTilt.batch(t, gyro, accel)
    np.testing.assert_allclose(out, reference, atol=1e-12)


def test_complementary_filter_passes_upside_down_without_a_two_pi_jump():
    # A full turn at 1 rev/s: θa wraps at ±pi, the filter must not swing back the long way.
    rate = 2 * math.pi
    t = np.arange(0, 1.5, 0.002)
    truth = wrap_angle(rate * t)
    gyro = np.column_stack([np.full(len(t), rate), np.zeros(len(t)), np.zeros(len(t))])
    accel = np.column_stack([np.zeros(len(t)), 9.81 * np.sin(truth), 9.81 * np.cos(truth)])
    out = ComplementaryFilter.batch(t, gyro, accel, EstimatorParams(alpha=0.98))
    np.testing.assert_array_less(np.abs(wrap_angle(out - truth)), 0.01)
    assert np.all((out >= -math.pi) & (out < math.pi))


def test_duplicate_and_backwards_stamps_are_skipped_and_counted():
    estimator = GyroIntegrator()
    out = run(estimator, [1.0, 1.1, 1.1, 0.5, 1.2], [(1.0, 0, 0)] * 5, [FLAT] * 5)
    assert out == pytest.approx([0.0, 0.1, None, None, 0.2])
    assert estimator.skipped.nonpositive_dt == 2


def test_stray_stamp_from_the_far_future_does_not_stop_the_stream():
    estimator = GyroIntegrator()
    out = run(estimator, [1.0, 1.1, 5000.0, 1.2], [(1.0, 0, 0)] * 4, [FLAT] * 4)
    assert out == pytest.approx([0.0, 0.1, None, 0.2])
    assert estimator.skipped.gap == 1


def test_real_gap_is_not_integrated_and_the_time_base_restarts():
    estimator = GyroIntegrator(EstimatorParams(max_gap=0.5))
    out = run(estimator, [1.0, 1.1, 4.0, 4.1, 4.2], [(1.0, 0, 0)] * 5, [FLAT] * 5)
    # 4.0 is held as the gap candidate; 4.1 follows it, so the stream resumed there.
    assert out == pytest.approx([0.0, 0.1, None, 0.1, 0.2])


def test_complementary_filter_reseeds_from_the_accelerometer_after_a_gap():
    estimator = ComplementaryFilter(EstimatorParams(alpha=0.99))
    out = run(estimator, [1.0, 1.01, 9.0, 9.01], [(0, 0, 0)] * 4,
              [FLAT, FLAT, STANDING, STANDING])
    assert out[:3] == pytest.approx([0.0, 0.0, None])
    assert out[3] == pytest.approx(-math.pi / 2)


def test_fixed_sample_time_ignores_the_stamps():
    estimator = GyroIntegrator(EstimatorParams(sample_time=0.04))
    out = run(estimator, [0.0, 0.0, -5.0, 100.0], [(1.0, 0, 0)] * 4, [FLAT] * 4)
    assert out == pytest.approx([0.0, 0.04, 0.08, 0.12])


def test_parameter_change_applies_from_the_next_sample():
    estimator = ComplementaryFilter(EstimatorParams(alpha=1.0, sample_time=0.1))
    estimator.update(0.0, (0, 0, 0), FLAT)
    estimator.params = EstimatorParams(alpha=0.0, sample_time=0.1)
    assert estimator.update(0.1, (0, 0, 0), STANDING) == pytest.approx(-math.pi / 2)


def test_switching_between_fixed_and_stamped_steps_continues_the_estimate():
    estimator = GyroIntegrator(EstimatorParams(sample_time=0.0))
    assert estimator.update(10.0, (1.0, 0, 0), FLAT) == 0.0
    assert estimator.update(10.5, (1.0, 0, 0), FLAT) == pytest.approx(0.5)
    estimator.params = EstimatorParams(sample_time=0.04)
    assert estimator.update(10.6, (1.0, 0, 0), FLAT) == pytest.approx(0.54)
    estimator.params = EstimatorParams(sample_time=0.0)
    # the step is taken from the stamp of the last sample, integrated at a fixed step
    assert estimator.update(10.7, (1.0, 0, 0), FLAT) == pytest.approx(0.64)


def test_reset_restarts_each_estimate():
    estimator = ComplementaryFilter()
    estimator.update(0.0, (0, 0, 0), FLAT)
    estimator.reset()
    assert estimator.update(0.0, (0, 0, 0), STANDING) == pytest.approx(-math.pi / 2)


@pytest.mark.parametrize('field,value', [('alpha', 1.01), ('alpha', math.nan),
                                         ('sample_time', -0.1), ('max_gap', 0.0),
                                         ('gyro_bias', math.inf)])
def test_out_of_range_parameter_is_refused_naming_it(field, value):
    with pytest.raises(ValueError, match=field):
        EstimatorParams(**{field: value})


def irregular_stream(n=3000, seed=7):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.002, 0.02, n))
    t[100] = t[99]             # duplicate stamp
    t[200] = t[199] - 0.3      # backwards
    t[300:] += 2.0             # a real gap
    t[900] = 1e6               # a stray from the future
    truth = np.cumsum(rng.normal(0, 0.05, n))
    gyro = rng.normal(0, 0.3, (n, 3))
    accel = np.column_stack([rng.normal(0, 1, n), 9.81 * np.sin(truth), 9.81 * np.cos(truth)])
    accel[400] = 0.0
    gyro[500, 0] = np.nan
    accel[600, 2] = np.inf
    return t, gyro, accel


@pytest.mark.parametrize('estimator_class', [GyroIntegrator, AccelTilt, ComplementaryFilter])
@pytest.mark.parametrize('params', [
    EstimatorParams(gyro_bias=0.02, accel_bias_y=0.1, accel_bias_z=-0.1, alpha=0.98),
    EstimatorParams(alpha=0.5, sample_time=0.01),
    EstimatorParams(alpha=0.999, max_gap=0.015),
])
def test_batch_gives_the_per_sample_numbers(estimator_class, params):
    t, gyro, accel = irregular_stream()
    estimator = estimator_class(params)
    per_sample = np.array([np.nan if v is None else v for v in run(estimator, t, gyro, accel)])
    batch = estimator_class.batch(t, gyro, accel, params)
    np.testing.assert_array_equal(np.isnan(batch), np.isnan(per_sample))
    np.testing.assert_allclose(batch, per_sample, atol=1e-12, rtol=0)
    assert estimator.skipped.total == int(np.isnan(per_sample).sum())


def test_batch_classifies_stamps_as_the_timer_does():
    t = np.array([0.0, 0.1, 0.1, 0.05, 0.2, 3.0, 3.1, 9e9, 3.2])
    steps, dt = classify_steps(t, 0.0, 0.5)
    timer = SampleTimer()
    expected = [timer.step(tk, 0.0, 0.5) for tk in t]
    assert steps.tolist() == [s for s, _ in expected]
    np.testing.assert_allclose(dt, [d for _, d in expected])
    assert steps.tolist() == [Step.FIRST, Step.OK, Step.NONPOSITIVE, Step.NONPOSITIVE, Step.OK,
                              Step.GAP, Step.RESTART, Step.GAP, Step.OK]


def test_a_sample_with_any_one_value_not_finite_is_marked_and_only_that_sample():
    t, gyro, accel = np.arange(8.0), np.ones((8, 3)), np.ones((8, 3))
    t[0] = np.nan
    gyro[1, 0], gyro[2, 1], gyro[3, 2] = np.inf, np.nan, -np.inf
    accel[4, 0], accel[5, 1], accel[6, 2] = np.nan, np.inf, np.nan
    assert finite_samples(t, gyro, accel).tolist() == [False] * 7 + [True]
    assert finite_samples(t[7:], gyro[7:], accel[7:]).tolist() == [True]


@pytest.mark.parametrize('alpha,ts', [(0.9, 0.025), (0.98, 0.04), (0.5, 0.01)])
def test_transfer_functions_are_complementary(alpha, ts):
    w = np.linspace(0.01, math.pi / ts, 50)
    _, ha = signal.dfreqresp(accel_lowpass(alpha, ts), w * ts)
    _, hg = signal.dfreqresp(gyro_highpass(alpha, ts), w * ts)
    np.testing.assert_allclose(ha + hg, 1.0, atol=1e-12)
    assert abs(ha[0]) > 0.9 and abs(hg[0]) < 0.1     # Ha low-pass, Hg high-pass
    assert time_constant(alpha, ts) == pytest.approx(alpha * ts / (1 - alpha))


def test_eq_3_3_transfer_function_reproduces_the_filter():
    alpha, ts = 0.9, 0.04
    rng = np.random.default_rng(3)
    theta_a = rng.normal(0, 0.1, 200)
    # θc = Ha·θa + (Ts·α·z/(z−α))·ω; with ω = 0 only the low-pass on θa remains.
    accel = np.column_stack([np.zeros(200), np.sin(theta_a), np.cos(theta_a)])
    out = ComplementaryFilter.batch(np.arange(200) * ts, np.zeros((200, 3)), accel,
                                    EstimatorParams(alpha=alpha, sample_time=ts))
    ha = accel_lowpass(alpha, ts)
    expected, _ = signal.lfilter(ha.num, ha.den, theta_a, zi=[alpha * theta_a[0]])
    np.testing.assert_allclose(out[1:], expected[1:], atol=1e-12)


def test_complementary_filter_upside_down_keeps_its_branch_through_taps():
    # Lying upside down, θa near ±pi flips across the wrap on every tap: no turn may slip.
    n, rate, angle = 3000, 200.0, math.pi - 0.01
    t = np.arange(n) / rate
    accel = np.tile([0.0, 9.81 * math.sin(angle), 9.81 * math.cos(angle)], (n, 1))
    accel += np.random.default_rng(5).normal(0.0, 0.3, (n, 3))
    accel[::97, 1] += 60.0 * np.sign(np.sin(np.arange(len(accel[::97]))))
    params = EstimatorParams(alpha=0.98)
    estimate = ComplementaryFilter.batch(t, np.zeros((n, 3)), accel, params)
    loop = run(ComplementaryFilter(params), t, np.zeros((n, 3)), accel)
    np.testing.assert_allclose(loop, estimate, rtol=0, atol=1e-12)
    assert np.max(np.abs(wrap_angle(estimate[400:] - angle))) < math.radians(10.0)


@pytest.mark.parametrize('full_scale,clipped_is_trusted', [
    (math.radians(250.0), False), (0.0, True)])
def test_saturation_option_takes_theta_a_on_clipped_samples_only(full_scale,
                                                                 clipped_is_trusted):
    params = EstimatorParams(alpha=0.9, sample_time=0.01, saturation=True,
                             gyro_full_scale=full_scale)
    clipped = math.radians(250.0) * 32767 / 32768
    out = run(ComplementaryFilter(params), [0, 1, 2], [(0, 0, 0), (clipped, 0, 0), (1.0, 0, 0)],
              [FLAT, STANDING, STANDING])
    integrated = 0.1 * -math.pi / 2 + 0.9 * 0.01 * clipped
    assert out[1] == pytest.approx(integrated if clipped_is_trusted else -math.pi / 2)
