"""
The time step of each sample: the lab's fixed Ts, or the spacing of the stamps.

With ``sample_time > 0`` every sample is ``sample_time`` after the previous one and the
stamps are not looked at (the lab's discrete-time filters, Ts = 0.04 s). With
``sample_time == 0`` the step is the stamp difference, and two kinds of stamp are refused
rather than integrated:

* a duplicate or backwards stamp (dt <= 0): the sample is skipped; the next sample's step
  is taken from the last accepted stamp, so a stray sample from the past costs nothing;
* a stamp more than ``max_gap`` after the last accepted one: the sample is skipped and held
  as a candidate. If the next sample follows the candidate closely, the stream really did
  resume after a gap and the estimator restarts its time base there (``RESTART``); if it
  follows the old stamp, the candidate was a stray from the future and is forgotten.
"""

import enum
import math

import numpy as np


class Step(enum.IntEnum):
    """What a sample's stamp means for an estimator."""

    FIRST = 0        # first sample: seeds the estimate, nothing to integrate
    OK = 1           # integrate over dt
    RESTART = 2      # first sample after a gap: re-seed the time base, do not integrate
    NONPOSITIVE = 3  # dt <= 0: skip
    GAP = 4          # dt > max_gap: skip (held as the candidate for a restart)


class SampleTimer:
    """Turn sample stamps (s) into time steps (s) under the policy of this module."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget all stamps: the next sample is FIRST."""
        self._last: float | None = None
        self._candidate: float | None = None

    def step(self, t: float, sample_time: float, max_gap: float) -> tuple[Step, float]:
        """
        Classify the sample stamped ``t`` (s); return the step kind and dt (s).

        The last stamp is kept with a fixed ``sample_time`` too, so a change between the
        two policies takes effect on the next sample without re-seeding the estimate.
        """
        if sample_time > 0.0:
            first = self._last is None
            self._last = t
            self._candidate = None
            return (Step.FIRST, 0.0) if first else (Step.OK, sample_time)
        if self._last is None:
            self._last = t
            return Step.FIRST, 0.0
        dt = t - self._last
        if 0.0 < dt <= max_gap:
            self._last = t
            self._candidate = None
            return Step.OK, dt
        if self._candidate is not None and 0.0 < t - self._candidate <= max_gap:
            self._last = t
            self._candidate = None
            return Step.RESTART, 0.0
        if dt <= 0.0:
            return Step.NONPOSITIVE, 0.0
        self._candidate = t
        return Step.GAP, 0.0


def classify_steps(t: np.ndarray, sample_time: float,
                   max_gap: float) -> tuple[np.ndarray, np.ndarray]:
    """Classify a whole stamp array (s) as a fresh SampleTimer would; return (steps, dt)."""
    n = len(t)
    steps = np.full(n, Step.OK, dtype=np.int8)
    dt = np.empty(n)
    if n == 0:
        return steps, dt
    if sample_time > 0.0:
        dt[:] = sample_time
    else:
        dt[1:] = np.diff(t)
        if not np.all((dt[1:] > 0.0) & (dt[1:] <= max_gap)):
            return _classify_irregular(t, max_gap)
    steps[0] = Step.FIRST
    dt[0] = 0.0
    return steps, dt


def _classify_irregular(t: np.ndarray, max_gap: float) -> tuple[np.ndarray, np.ndarray]:
    timer = SampleTimer()
    steps = np.empty(len(t), dtype=np.int8)
    dt = np.empty(len(t))
    for k, tk in enumerate(t.tolist()):
        steps[k], dt[k] = timer.step(tk, 0.0, max_gap)
    return steps, dt


def finite_samples(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """
    Return the (N,) mask of the samples whose stamp t (N,) and readings (N, 3) are finite.

    Column by column: a reduction over each row's three values (``all(axis=1)``) costs
    about ten times as much as these seven passes.
    """
    finite = np.isfinite(t)
    for column in (*gyro.T, *accel.T):
        finite &= np.isfinite(column)
    return finite


def is_finite(*values: float) -> bool:
    """Return True when every value is a finite float."""
    return all(math.isfinite(v) for v in values)
