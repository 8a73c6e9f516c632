"""
Amplitude responses of the complementary filter's two branches (lab eq. 3.3/3.4, Fig. 3.6).

Ha(z) = (1−α)·z/(z − α) low-passes the accelerometer angle, Hg(z) = α·(z − 1)/(z − α)
high-passes the gyro angle, and Ha + Hg = 1. Frequencies are in Hz, the sample time Ts in s.
"""

import math

from minseg_tilt.core.estimators import accel_lowpass, gyro_highpass
import numpy as np
from scipy import signal


def _check(alpha: float, sample_time: float) -> None:
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f'alpha must be in [0, 1], got {alpha}')
    if not (math.isfinite(sample_time) and sample_time > 0.0):
        raise ValueError(f'the sample time must be positive, got {sample_time} s')


def amplitude_responses(alpha: float, sample_time: float, frequencies: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Return |Ha| and |Hg| at ``frequencies`` (Hz, up to the Nyquist 1/(2·Ts))."""
    _check(alpha, sample_time)
    w = 2.0 * math.pi * np.asarray(frequencies, dtype=float) * sample_time  # rad/sample
    _, ha = signal.dfreqresp(accel_lowpass(alpha, sample_time), w)
    _, hg = signal.dfreqresp(gyro_highpass(alpha, sample_time), w)
    return np.abs(ha), np.abs(hg)


def crossover_frequency(alpha: float, sample_time: float) -> float:
    """
    Return the frequency (Hz) where |Ha| = |Hg|, or NaN when they never meet.

    (1−α) = α·|e^{jωTs} − 1| = 2α·sin(ωTs/2), so ωTs = 2·asin((1−α)/(2α)); for α < 1/3 the
    accelerometer branch dominates up to the Nyquist frequency.
    """
    _check(alpha, sample_time)
    if alpha == 0.0:
        return math.nan
    ratio = (1.0 - alpha) / (2.0 * alpha)
    if ratio > 1.0:
        return math.nan
    return 2.0 * math.asin(ratio) / (2.0 * math.pi * sample_time)
