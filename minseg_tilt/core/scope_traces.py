"""
Streams decimated for a screen: min/max buckets, as a digital oscilloscope's peak detect.

A 1 kHz stream is kept as one (time, min, max) bucket per ``bucket`` seconds (10 ms by
default), so a spike one sample wide still shows, and the memory is bounded by the
longest window. :meth:`Trace.render` re-buckets the last window to the number of points
a plot can show. Times are in s on any monotonic clock; values in the stream's unit.
"""

import math

import numpy as np

BUCKET = 0.01  # s: the finest resolution kept (100 buckets/s)
LONGEST_WINDOW = 60.0  # s: the longest window the scope offers
SCREEN_POINTS = 600  # buckets a rendered window has at most (two points each)


class Trace:
    """One scalar stream as min/max buckets of ``bucket`` s, ``span`` s of them at most."""

    def __init__(self, bucket: float = BUCKET, span: float = LONGEST_WINDOW) -> None:
        if not (bucket > 0.0 and span >= bucket):
            raise ValueError(f'need 0 < bucket <= span, got bucket {bucket}, span {span}')
        self.bucket = bucket
        self._ring = np.empty((int(math.ceil(span / bucket)) + 1, 3))  # closed buckets
        self._size = 0  # buckets in the ring
        self._next = 0  # where the next closed bucket goes
        self._open: list[float] | None = None  # [start, min, max] of the bucket being filled
        self.count = 0  # samples added (finite or not), for a rate or a test
        self.last = math.nan  # the latest finite value

    def add(self, t: float, value: float) -> None:
        """Add one sample at time ``t`` (s); a non-finite value is counted, not drawn."""
        self.count += 1
        if not math.isfinite(value):
            return
        self.last = value
        current = self._open
        if current is not None and t < current[0] + self.bucket:
            if value < current[1]:
                current[1] = value
            elif value > current[2]:
                current[2] = value
            return
        if current is not None:
            self._ring[self._next] = current
            self._next = (self._next + 1) % self._ring.shape[0]
            self._size = min(self._size + 1, self._ring.shape[0])
        self._open = [t, value, value]

    def buckets(self) -> np.ndarray:
        """Return every bucket kept, oldest first, as an (N, 3) array of t, min, max."""
        if self._size < self._ring.shape[0]:
            closed = self._ring[:self._size]
        else:
            closed = np.concatenate((self._ring[self._next:], self._ring[:self._next]))
        if self._open is None:
            return closed.copy()
        return np.concatenate((closed, np.array([self._open])))

    def snapshot(self) -> 'Trace':
        """Return a copy of the buckets kept (cheap: one array), to render while adding."""
        copy = Trace.__new__(Trace)
        copy.bucket, copy.count, copy.last = self.bucket, self.count, self.last
        copy._ring = self.buckets()
        copy._size, copy._next, copy._open = copy._ring.shape[0], 0, None
        return copy

    def render(self, now: float, window: float, points: int = SCREEN_POINTS) -> list:
        """
        Return the last ``window`` s before ``now`` as [[t, v], ...] for a line plot.

        Buckets are merged so that at most ``points`` remain; each gives its minimum and
        its maximum at its start time (two points), so the drawn envelope keeps every peak.
        """
        rows = self.buckets()
        rows = rows[rows[:, 0] >= now - window]
        if rows.shape[0] == 0:
            return []
        width = window / max(points, 1)
        group = np.floor((rows[:, 0] - (now - window)) / width)
        starts = np.flatnonzero(np.r_[True, group[1:] != group[:-1]])
        t = rows[starts, 0]
        low = np.minimum.reduceat(rows[:, 1], starts)
        high = np.maximum.reduceat(rows[:, 2], starts)
        out = np.empty((2 * t.size, 2))
        out[0::2, 0] = out[1::2, 0] = t
        out[0::2, 1], out[1::2, 1] = low, high
        single = low == high  # one value only: one point, not two on top of each other
        keep = np.ones(2 * t.size, dtype=bool)
        keep[1::2] = ~single
        return np.round(out[keep], 6).tolist()


def median_interval(stamps: np.ndarray) -> float:
    """Return the median spacing (s) of increasing ``stamps`` (s), NaN with fewer than two."""
    differences = np.diff(np.asarray(stamps, dtype=float))
    differences = differences[differences > 0.0]
    return float(np.median(differences)) if differences.size else math.nan
