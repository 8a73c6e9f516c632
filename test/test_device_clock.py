"""DeviceClock: device micros() or a nominal rate to strictly increasing host stamps (s)."""

import math
import random
import statistics

from hypothesis import given, settings, strategies as st
from minseg_tilt.core.device_clock import DeviceClock, MIN_STEP
import pytest

HOST0 = 1_700_000_000.0  # s; wall-clock epoch time, as ROS stamps carry it
SETTLED = 8000  # samples (8 s at 1 kHz) after which the clock has fitted the board's rate
TRACKS = (-10e-6, 100e-6)  # s; settled stamps minus (true time + least delay) lie within


def usb_stream(n: int, *, seed: int, period_us: int = 1000, skew: float = 0.0,
               delay=None, chunk: int = 4, t0_us: int = 7_000_000, host0: float = HOST0):
    """
    Return (arrivals, t_us, true times) as a port delivers them.

    Samples are taken every period_us of device time, which runs 1 + skew times slower than
    the host's; they are read in groups of up to chunk samples that arrive together, a
    random delay after the newest of them was taken.
    """
    rng = random.Random(seed)
    delay = delay or (lambda r: r.expovariate(1 / 0.0005))
    arrivals, stamps_us, true = [], [], []
    i = 0
    while i < n:
        group = range(i, min(n, i + rng.randint(1, chunk)))
        taken = [host0 + k * period_us * 1e-6 * (1 + skew) for k in group]
        arrival = max(taken[-1] + delay(rng), arrivals[-1] if arrivals else -math.inf)
        for k, when in zip(group, taken):
            arrivals.append(arrival)
            stamps_us.append((t0_us + k * period_us) % 2**32)
            true.append(when)
        i = group.stop
    return arrivals, stamps_us, true


def run(clock: DeviceClock, arrivals, t_us) -> list[float]:
    return [clock.stamp(a, t) for a, t in zip(arrivals, t_us)]


def spacing(stamps: list[float]) -> list[float]:
    return [b - a for a, b in zip(stamps, stamps[1:])]


def assert_increasing_and_not_late(stamps, arrivals):
    assert all(d > 0 for d in spacing(stamps))
    assert all(s <= a for s, a in zip(stamps, arrivals))


@pytest.mark.parametrize('skew', [0.0, 0.005, -0.005])
@pytest.mark.parametrize('delay, least_delay', [
    (lambda r: r.expovariate(1 / 0.0005), 0.0),
    (lambda r: r.uniform(0.0002, 0.003), 0.0002),
])
def test_stamp_spacing_is_the_device_spacing_not_the_arrival_jitter(skew, delay, least_delay):
    arrivals, t_us, true = usb_stream(20_000, seed=1, skew=skew, delay=delay, chunk=8)
    stamps = run(DeviceClock(1000.0), arrivals, t_us)
    assert_increasing_and_not_late(stamps, arrivals)
    device_step = 1e-3 * (1 + skew)
    arrival_error = [abs(d - device_step) for d in spacing(arrivals[SETTLED:])]
    stamp_error = sorted(abs(d - device_step) for d in spacing(stamps[SETTLED:]))
    assert statistics.mean(arrival_error) > 5e-4  # the jitter the clock has to remove
    assert stamp_error[len(stamp_error) * 99 // 100] < 1e-6
    assert stamp_error[-1] < 100e-6  # where a new least-delayed sample corrects the offset
    # each stamp is the sample's true time plus (about) the least delay of the link
    late = [s - t - least_delay for s, t in zip(stamps[SETTLED:], true[SETTLED:])]
    assert TRACKS[0] < min(late) and max(late) < TRACKS[1]


def test_micros_wrapping_at_2_32_changes_no_stamp():
    arrivals, across, _ = usb_stream(6000, seed=2, t0_us=2**32 - 3_000_000)
    _, within, _ = usb_stream(6000, seed=2, t0_us=1_000_000)
    assert across[2999] > across[3000]  # the wrap falls in the middle
    clock = DeviceClock(1000.0)
    assert run(clock, arrivals, across) == run(DeviceClock(1000.0), arrivals, within)
    assert clock.resets == 0


def test_a_board_reset_is_counted_and_the_clock_reanchors_to_the_new_micros():
    arrivals, t_us, true = usb_stream(14_000, seed=3)
    restart = 4000  # the board resets and its micros() starts again from 0.5 s
    t_us = t_us[:restart] + [500_000 + 1000 * k for k in range(len(t_us) - restart)]
    clock = DeviceClock(1000.0)
    stamps = run(clock, arrivals, t_us)
    assert clock.resets == 1
    assert_increasing_and_not_late(stamps, arrivals)
    late = [s - t for s, t in zip(stamps[restart + SETTLED:], true[restart + SETTLED:])]
    assert TRACKS[0] < min(late) and max(late) < TRACKS[1]


@pytest.mark.parametrize('device_jump, host_jump', [(100.0, 0.0), (0.0, 10.0)])
def test_device_time_far_from_the_arrivals_reanchors_without_a_reset(device_jump, host_jump):
    """Device time leaps ahead of the arrivals, or the arrivals leap ahead of it."""
    arrivals, t_us, true = usb_stream(14_000, seed=4)
    gap = 3000
    t_us = t_us[:gap] + [(t + round(device_jump * 1e6)) % 2**32 for t in t_us[gap:]]
    arrivals = arrivals[:gap] + [a + host_jump for a in arrivals[gap:]]
    true = true[:gap] + [t + host_jump for t in true[gap:]]
    clock = DeviceClock(1000.0)
    stamps = run(clock, arrivals, t_us)
    assert clock.resets == 0
    assert_increasing_and_not_late(stamps, arrivals)
    late = [s - t for s, t in zip(stamps[gap + SETTLED:], true[gap + SETTLED:])]
    assert TRACKS[0] < min(late) and max(late) < TRACKS[1]


def test_reanchor_forgets_the_offset():
    arrivals, t_us, _ = usb_stream(2000, seed=5)
    later = arrivals[-1] + 3.0  # reconnected 3 s later; the device time says 1 ms
    kept, forgot = DeviceClock(1000.0), DeviceClock(1000.0)
    run(kept, arrivals, t_us)
    run(forgot, arrivals, t_us)
    forgot.reanchor()
    assert kept.stamp(later, t_us[-1] + 1000) < later - 2.9
    assert later - 0.05 < forgot.stamp(later, t_us[-1] + 1000) <= later
    assert forgot.resets == 0


def test_a_burst_read_at_start_gets_device_spaced_stamps_before_its_arrival():
    clock = DeviceClock(1000.0)
    stamps = [clock.stamp(HOST0, 1000 * k) for k in range(8)]
    assert_increasing_and_not_late(stamps, [HOST0] * 8)
    assert spacing(stamps) == pytest.approx([1e-3] * 7, rel=0.02)


@pytest.mark.parametrize('rate_error', [0.0, 0.02, -0.02])
def test_without_micros_arrivals_are_smoothed_against_the_nominal_period(rate_error):
    rng = random.Random(6)
    period = 0.01 * (1 + rate_error)  # the board's real period; nominal is 10 ms
    taken = [HOST0 + k * period for k in range(6000)]
    arrivals = [t + rng.uniform(0.0, 0.004) for t in taken]
    clock = DeviceClock(100.0)
    stamps = [clock.stamp(a, None) for a in arrivals]
    assert_increasing_and_not_late(stamps, arrivals)
    settled = 3000  # 30 s: the real rate has been fitted
    steps = spacing(stamps[settled:])
    assert statistics.pstdev(spacing(arrivals[settled:])) > 1e-3
    assert statistics.pstdev(steps) < 20e-6
    assert statistics.mean(steps) == pytest.approx(period, rel=1e-3)
    assert max(a - s for s, a in zip(stamps[settled:], arrivals[settled:])) < 0.005


arrival_steps = st.one_of(st.just(0.0), st.floats(-2.0, 2.0), st.floats(0.0, 0.002))
device_times = st.one_of(st.none(), st.integers(0, 2**32 - 1), st.integers(0, 5000))


@settings(max_examples=400, deadline=None)
@given(st.sampled_from([0.0, HOST0, -50.0]), st.sampled_from([1.0, 100.0, 1000.0]),
       st.lists(st.tuples(arrival_steps, device_times, st.booleans()), max_size=200))
def test_stamps_strictly_increase_and_are_never_late_when_arrivals_leave_room(
        start, rate, steps):
    """Arrivals may stand still or go backwards; t_us may be absent, random or a small step."""
    clock = DeviceClock(rate)
    arrival, t_us, previous = start, 0, None
    for arrival_step, device, relative in steps:
        arrival += arrival_step
        if device is not None:
            t_us = (t_us + device) % 2**32 if relative else device
        stamp = clock.stamp(arrival, None if device is None else t_us)
        if previous is not None:
            earliest = max(previous + MIN_STEP, math.nextafter(previous, math.inf))
            assert stamp >= earliest
            assert stamp <= max(arrival, earliest)
        else:
            assert stamp <= arrival
        previous = stamp


@pytest.mark.parametrize('rate', [0.0, -100.0, math.nan, math.inf])
def test_a_nominal_rate_that_is_not_a_positive_number_is_refused(rate):
    with pytest.raises(ValueError, match='nominal rate'):
        DeviceClock(rate)


@pytest.mark.parametrize('arrival', [math.nan, math.inf])
def test_an_arrival_that_is_not_finite_is_refused(arrival):
    with pytest.raises(ValueError, match='arrival'):
        DeviceClock(100.0).stamp(arrival, None)
