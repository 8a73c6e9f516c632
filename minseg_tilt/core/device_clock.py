"""
Stamps in host time (s) for samples timed by the board's micros() or by a nominal rate.

A sample arrives some unknown delay d >= 0 after it was taken: arrival = offset + x + d,
with x the device time. The stamp follows the device time, stamp = offset' + slope * x, and
offset' tracks the lower envelope of the arrivals (the least-delayed samples): it is pulled
down to any arrival it would pass and creeps up slowly otherwise, so the spacing of the
stamps is the device's sample spacing, not the USB jitter. The slope (the board's clock
rate against the host's) is fitted robustly to the per-window minima of arrival minus
device time: first against slope 1, then again against the fitted slope, so the clock has
settled some 7 s of device time after it starts. Without micros() the device time is the
sample count over the nominal rate.
"""

from collections import deque
import math
import statistics

T_US_MODULUS = 1 << 32
MIN_STEP = 1e-6  # s; least spacing of two stamps
PULL_RESERVE = 8 * MIN_STEP  # s; a stamp pulled down to its arrival stays this far before it,
# so samples read with it that are pulled down too still fit before the arrival
WINDOW = 1.0  # s of device time per minimum-delay window of the slope fit
SLOPE_WINDOWS = 16  # windows kept for the slope fit
MIN_SLOPE_WINDOWS = 3  # windows needed before the slope is fitted
MAX_DEVICE_SKEW = 0.02  # a crystal or ceramic resonator is never off by more
MAX_NOMINAL_SKEW = 0.5  # a configured rate may be far from the board's real one
SETTLING_CREEP = 1e-2  # offset rise per device second until the envelope is found
CREEP = 5e-5  # after that: the allowance for crystal drift and slope error
FORWARD_JUMP = 1.0  # s; device time this far past the arrival is a gap, not jitter
BACKWARD_JUMP = 5.0  # s; this far behind, more than any port buffers: the clock fell back
ANCHOR_PERIODS = 10  # a first stamp lies this many nominal periods before its arrival...
MAX_ANCHOR_MARGIN = 0.02  # s; ...but no more than this, leaving room for a first burst
UNTIMED_LAG_PERIODS = 10  # without micros(), stamps lag arrivals by at most this many...
MIN_UNTIMED_LAG = 0.05  # s; ...periods, or this long if that is longer


def _after(stamp: float) -> float:
    """Return the earliest stamp allowed after stamp (s)."""
    return max(stamp + MIN_STEP, math.nextafter(stamp, math.inf))


class DeviceClock:
    """
    Map device time (micros(), or sample count at a nominal rate) to host time in seconds.

    stamp() returns strictly increasing stamps. A stamp is never later than its arrival,
    unless the arrival is not after the previous stamp (arrivals that stand still or go
    backwards): then it is the previous stamp plus MIN_STEP.
    """

    def __init__(self, nominal_rate_hz: float) -> None:
        if not (math.isfinite(nominal_rate_hz) and nominal_rate_hz > 0.0):
            raise ValueError(
                f'nominal rate must be a positive number of Hz, got {nominal_rate_hz}')
        self.period = 1.0 / nominal_rate_hz
        self.resets = 0
        self._anchor_margin = min(MAX_ANCHOR_MARGIN, ANCHOR_PERIODS * self.period)
        self._untimed_lag = max(MIN_UNTIMED_LAG, UNTIMED_LAG_PERIODS * self.period)
        self._last: float | None = None  # last stamp returned, s
        self._anchored = False
        self._timed = False
        self._slope = 1.0
        self._slope_known = False
        self._coarse = True  # the window minima were picked against an unfitted slope
        self._minima: deque[tuple[float, float]] = deque(maxlen=SLOPE_WINDOWS)
        self._arrival0 = 0.0
        self._raw = 0
        self._device_us = 0
        self._count = 0
        self._x = 0.0
        self._s = 0.0
        self._touched = False
        self._window = 0
        self._window_x = 0.0
        self._window_e = 0.0
        self._window_key = math.inf

    def reanchor(self) -> None:
        """Forget the offset (after a reconnect); stamps stay increasing, the slope is kept."""
        self._anchored = False

    def stamp(self, arrival: float, t_us: int | None) -> float:
        """
        Return the host time (s) a sample was taken at, given when it arrived (s).

        t_us is the device's micros() (uint32, wraps every ~71.6 min), or None to time the
        sample by the nominal rate. A t_us that goes backwards is a board reset (counted in
        resets); one that puts the sample more than FORWARD_JUMP after or BACKWARD_JUMP
        before its arrival is a gap. Each re-anchors the clock to the arrival.
        """
        if not math.isfinite(arrival):
            raise ValueError(f'arrival must be a finite time in s, got {arrival}')
        timed = t_us is not None
        if not self._anchored or timed != self._timed:
            return self._anchor(arrival, t_us)
        if timed:
            t_us %= T_US_MODULUS
            step_us = (t_us - self._raw) % T_US_MODULUS
            if step_us >= T_US_MODULUS // 2:
                self.resets += 1
                return self._anchor(arrival, t_us)
            self._raw = t_us
            self._device_us += step_us
            x = self._device_us * 1e-6
        else:
            self._count += 1
            x = self._count * self.period
        y = arrival - self._arrival0
        creep = CREEP if self._touched and self._slope_known else SETTLING_CREEP
        s = self._s + (self._slope + creep) * (x - self._x)
        if timed and not -BACKWARD_JUMP < s - y < FORWARD_JUMP:
            return self._anchor(arrival, t_us)
        if s > y:
            s = y - PULL_RESERVE
            self._touched = True
        elif not timed and y - s > self._untimed_lag:
            s = y - self._untimed_lag
        self._x = x
        self._track_minimum(x, y)
        return self._emit(arrival, s)

    def _anchor(self, arrival: float, t_us: int | None) -> float:
        timed = t_us is not None
        if timed != self._timed:
            self._slope = 1.0
            self._slope_known = False
            self._coarse = True
        self._anchored = True
        self._timed = timed
        self._arrival0 = arrival
        self._raw = 0 if t_us is None else t_us % T_US_MODULUS
        self._device_us = 0
        self._count = 0
        self._x = 0.0
        self._touched = False
        self._minima.clear()
        self._window = 0
        self._window_key = math.inf
        self._track_minimum(0.0, 0.0)
        return self._emit(arrival, -self._anchor_margin)

    def _emit(self, arrival: float, s: float) -> float:
        """Return the stamp for s (s after the anchor arrival), bounded as the class says."""
        stamp = min(self._arrival0 + s, arrival)
        if self._last is not None and stamp < _after(self._last):
            stamp = _after(self._last)
            s = stamp - self._arrival0
        self._s = s
        self._last = stamp
        return stamp

    def _track_minimum(self, x: float, y: float) -> None:
        """
        Keep each window's least-delayed sample (x, y - x); refit the slope per window.

        The least-delayed sample is the one least late against the current slope: against
        slope 1 a fast or slow board would always pick the end or the start of a window.
        """
        window = int(x // WINDOW)
        if window != self._window:
            if math.isfinite(self._window_key):
                self._minima.append((self._window_x, self._window_e))
                self._fit_slope()
            self._window = window
            self._window_key = math.inf
        key = y - self._slope * x
        if key < self._window_key:
            self._window_key = key
            self._window_x = x
            self._window_e = y - x

    def _fit_slope(self) -> None:
        """Fit the clock rate to the window minima (Theil-Sen: a stall raises a minimum or two)."""
        points = list(self._minima)
        if len(points) < MIN_SLOPE_WINDOWS:
            return
        half = len(points) // 2  # long baselines only: the minima jitter by microseconds
        slopes = [(e2 - e1) / (x2 - x1)
                  for i, (x1, e1) in enumerate(points)
                  for x2, e2 in points[i + half:] if x2 > x1]
        if not slopes:
            return
        bound = MAX_DEVICE_SKEW if self._timed else MAX_NOMINAL_SKEW
        skew = min(bound, max(-bound, statistics.median(slopes)))
        if abs(1.0 + skew - self._slope) > CREEP:
            self._touched = False  # the stamps may have fallen behind: find the envelope again
        self._slope = 1.0 + skew
        if self._coarse:
            self._minima.clear()  # picked against slope 1: pick them again against this one
            self._coarse = False
        else:
            self._slope_known = True
