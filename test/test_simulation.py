"""The simulated MinSeg: kinematics, sensor model and the sample generator."""

import math

from minseg_tilt.core.scaling import INT16_MAX, INT16_MIN, STANDARD_GRAVITY
from minseg_tilt.core.simulation import (
    lab_session, Move, SensorModel, Session, simulate, SimulatedMinSeg, still_session)
import numpy as np
import pytest

NOISELESS = SensorModel(gyro_bias_counts=(0, 0, 0), gyro_noise_density_dps=0.0,
                        accel_noise_density_ug=0.0, accel_offset_counts=(0, 0, 0))


def _segment(session, name):
    return next((start, end) for n, start, end in session.timeline() if n == name)


def test_lab_session_timeline_is_contiguous_and_one_minute():
    timeline = lab_session().timeline()
    assert timeline[0][1] == 0.0
    for (_, _, end), (_, start, _) in zip(timeline, timeline[1:]):
        assert start == end
    assert timeline[-1][2] == pytest.approx(60.0)
    names = [name for name, _, _ in timeline]
    for name in ('flat', 'stand up', 'slow tilting', 'fast rotation', 'sideways shaking',
                 'lie down'):
        assert name in names


def test_session_starts_and_ends_flat_standing_in_between():
    session = lab_session()
    kin = session.kinematics(np.array([0.0, 5.0, 14.0, 42.5, session.duration]))
    np.testing.assert_allclose(kin.theta, [0.0, 0.0, -math.pi / 2, -math.pi / 2, 0.0])


def test_rate_and_angular_accel_are_derivatives_of_the_angle():
    session = lab_session()
    dt = 1e-5
    t = np.arange(0.0, session.duration, 1e-3)
    before, here, after = (session.kinematics(t + d) for d in (-dt, 0.0, dt))
    np.testing.assert_allclose((after.theta - before.theta) / (2 * dt), here.rate, atol=1e-5)
    np.testing.assert_allclose((after.rate - before.rate) / (2 * dt), here.angular_accel,
                               atol=5e-3)


def test_motion_is_continuous_to_second_order_at_segment_boundaries():
    session = lab_session()
    boundaries = np.array([end for _, _, end in session.timeline()[:-1]])
    below, above = session.kinematics(boundaries - 1e-11), session.kinematics(boundaries + 1e-11)
    for field in ('theta', 'rate', 'angular_accel', 'axle_accel'):
        np.testing.assert_allclose(getattr(below, field), getattr(above, field), atol=1e-6)


def test_specific_force_has_gravity_centripetal_and_tangential_terms():
    session = lab_session(imu_height=0.1)
    kin = session.kinematics(np.arange(0.0, session.duration, 0.01))
    a_y, a_z = session.specific_force(kin)
    g, h, th = STANDARD_GRAVITY, 0.1, kin.theta
    np.testing.assert_allclose(
        a_y, g * np.sin(th) + kin.axle_accel * np.cos(th) + h * kin.rate ** 2, atol=1e-12)
    np.testing.assert_allclose(
        a_z, g * np.cos(th) - kin.axle_accel * np.sin(th) - h * kin.angular_accel, atol=1e-12)


def test_noiseless_accelerometer_angle_equals_truth_at_rest():
    session = lab_session()
    rec = simulate(session, 100.0, NOISELESS)
    kin = session.kinematics(rec.t)
    rest = (kin.rate == 0.0) & (kin.angular_accel == 0.0) & (kin.axle_accel == 0.0)
    assert rest.sum() > 0.5 * len(rec)
    accel = rec.accel
    angle = np.arctan2(accel[rest, 1], accel[rest, 2])
    np.testing.assert_allclose(angle, rec.truth[rest], atol=2.0 / 8192)
    np.testing.assert_allclose(accel[rest, 0], 0.0)


def test_shaking_moves_the_accelerometer_angle_but_not_the_truth():
    session = lab_session()
    rec = simulate(session, 100.0, NOISELESS)
    start, end = _segment(session, 'sideways shaking')
    inside = (rec.t >= start) & (rec.t < end)
    np.testing.assert_allclose(rec.truth[inside], -math.pi / 2)
    angle = np.arctan2(rec.accel[inside, 1], rec.accel[inside, 2])
    assert np.max(np.abs(angle - rec.truth[inside])) > math.radians(10.0)


@pytest.mark.parametrize('rate_hz', [25.0, 100.0])
def test_bias_compensated_gyro_integrates_to_the_stand_up_angle(rate_hz):
    session = lab_session()
    model = SensorModel(gyro_noise_density_dps=0.0, accel_noise_density_ug=0.0)
    rec = simulate(session, rate_hz, model)
    start, end = _segment(session, 'stand up')
    inside = (rec.t > start) & (rec.t <= end + 0.5)
    rate = (rec.counts[inside, 3] - model.gyro_bias_counts[0]) / model.gyro_scale
    change = np.sum(rate) / rate_hz  # lab eq. 2.2
    assert change == pytest.approx(-math.pi / 2, abs=1e-3)


def test_noise_std_matches_the_model():
    rate_hz = 100.0
    model = SensorModel()
    rec = simulate(still_session(200.0), rate_hz, model, seed=3)
    gyro_std = np.std(rec.gyro, axis=0)
    accel_std = np.std(rec.accel, axis=0)
    np.testing.assert_allclose(gyro_std, model.gyro_noise_std(rate_hz, with_quantisation=True),
                               rtol=0.03)
    np.testing.assert_allclose(accel_std,
                               model.accel_noise_std(rate_hz, with_quantisation=True),
                               rtol=0.03)


def test_noise_std_follows_the_datasheet_densities():
    model = SensorModel()
    assert model.gyro_noise_std(25.0) == pytest.approx(math.radians(0.005) * 5.0)
    assert model.accel_noise_std(25.0) == pytest.approx(400e-6 * STANDARD_GRAVITY * 5.0)
    assert model.gyro_noise_std(25.0, with_quantisation=True) > model.gyro_noise_std(25.0)


def test_still_session_shows_the_gyro_bias_and_accel_offsets():
    model = SensorModel()
    rec = simulate(still_session(20.0), 25.0, model, seed=1)
    assert len(rec) == 500
    np.testing.assert_array_equal(rec.truth, 0.0)
    np.testing.assert_array_equal(rec.rate, 0.0)
    mean = rec.counts.mean(axis=0)
    np.testing.assert_allclose(mean[3:], model.gyro_bias_counts, atol=1.0)
    np.testing.assert_allclose(mean[:3], np.add(model.accel_offset_counts, (0, 0, 8192)),
                               atol=3.0)


def test_fast_rotation_clips_the_gyro_at_exactly_int16_limits():
    session = lab_session()
    rec = simulate(session, 25.0)
    assert np.max(np.abs(rec.rate)) > math.radians(1.4 * 250.0)
    over = rec.rate * rec.model.gyro_scale + rec.model.gyro_bias_counts[0] > INT16_MAX + 100
    under = rec.rate * rec.model.gyro_scale + rec.model.gyro_bias_counts[0] < INT16_MIN - 100
    assert over.sum() >= 3
    np.testing.assert_array_equal(rec.counts[over, 3], INT16_MAX)
    np.testing.assert_array_equal(rec.counts[under, 3], INT16_MIN)
    start, end = _segment(session, 'fast rotation')
    assert np.all((rec.t[over] > start) & (rec.t[over] < end))


def test_a_fast_negative_rotation_clips_at_int16_min():
    spin = Session('spin', (Move('spin', 0.5, -math.radians(120.0)),))
    counts = simulate(spin, 50.0).counts[:, 3]
    assert np.count_nonzero(counts == INT16_MIN) >= 3
    assert np.count_nonzero(counts == INT16_MAX) == 0


def test_generator_gives_the_same_samples_as_simulate():
    session = lab_session()
    rec = simulate(session, 25.0, seed=7)
    board = SimulatedMinSeg(session, 25.0, seed=7)
    rows = list(board)
    assert len(rows) == len(rec)
    assert board.finished
    for k, (t, truth, sample) in enumerate(rows):
        assert t == rec.t[k]
        assert truth == rec.truth[k]
        assert sample.accel + sample.gyro == tuple(int(c) for c in rec.counts[k])
        assert (sample.seq, sample.t_us) == (k, k * 40_000)
        assert sample.temp == rec.model.temperature_raw
        assert sample == rec.raw_sample(k)
    with pytest.raises(StopIteration):
        board.next_sample()


def test_different_seeds_give_different_noise():
    a = simulate(still_session(2.0), 25.0, seed=1).counts
    b = simulate(still_session(2.0), 25.0, seed=2).counts
    assert not np.array_equal(a, b)
    np.testing.assert_array_equal(a, simulate(still_session(2.0), 25.0, seed=1).counts)


def test_seq_and_t_us_wrap_around():
    rec = simulate(still_session(2.0), 25.0, seq_start=65530, t_us_start=2 ** 32 - 100_000)
    seq, t_us = rec.seq.astype(np.int64), rec.t_us.astype(np.int64)
    assert seq[0] == 65530 and 0 in seq
    np.testing.assert_array_equal(np.diff(seq) % 2 ** 16, 1)
    assert t_us[0] == 2 ** 32 - 100_000 and t_us.min() < 100_000
    np.testing.assert_array_equal(np.diff(t_us) % 2 ** 32, 40_000)
    board = SimulatedMinSeg(still_session(2.0), 25.0, seq_start=65530,
                            t_us_start=2 ** 32 - 100_000)
    samples = [sample for _, _, sample in board]
    assert [s.seq for s in samples] == list(seq)
    assert [s.t_us for s in samples] == list(t_us)


def test_looping_generator_repeats_the_session_with_the_clock_running_on():
    session = still_session(1.0, angle=-math.pi / 2)
    board = SimulatedMinSeg(session, 20.0, loop=True)
    rows = [board.next_sample() for _ in range(3 * board.samples_per_pass + 5)]
    assert not board.finished
    times = np.array([t for t, _, _ in rows])
    np.testing.assert_allclose(np.diff(times), 0.05)
    assert [s.seq for _, _, s in rows] == list(range(len(rows)))
    np.testing.assert_array_equal([truth for _, truth, _ in rows], -math.pi / 2)


def test_looping_first_pass_equals_simulate():
    session = lab_session()
    rec = simulate(session, 25.0, seed=4)
    board = SimulatedMinSeg(session, 25.0, seed=4, loop=True)
    counts = [board.next_sample()[2] for _ in range(len(rec))]
    assert [s.accel + s.gyro for s in counts] == [tuple(int(c) for c in row)
                                                  for row in rec.counts]


@pytest.mark.parametrize('kwargs', [{'gyro_full_scale_dps': 300}, {'accel_full_scale_g': 3},
                                    {'gyro_noise_density_dps': -1.0},
                                    {'accel_offset_counts': (1, 2)}])
def test_sensor_model_rejects_invalid_settings(kwargs):
    with pytest.raises(ValueError):
        SensorModel(**kwargs)


def test_simulate_rejects_a_nonpositive_rate():
    with pytest.raises(ValueError):
        simulate(still_session(1.0), 0.0)
