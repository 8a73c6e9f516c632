"""
Offline estimators, kept apart from the causal filters: the smoother and offlineVQF.

``bench/accuracy.py`` calls :func:`offline_report` for its offline rows: on every recording
the smoother (:func:`minseg_tilt.core.smoother.smooth` with the causal Kalman filter's
parameters) and ``vqf.offlineVQF`` (default parameters, the median sample spacing), scored
like the causal filters, with the fraction of samples whose smoother error lies within ±2σ,
and the issue's targets checked against the causal rows.

Run on its own, it measures the smoother's time on a synthetic one-hour 1 kHz recording:
``.venv/bin/python bench/offline.py [--hours H] [--rate HZ]``.
"""

import argparse
from collections.abc import Callable
import math
from pathlib import Path
import resource
import sys
import time

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from minseg_tilt.core.kalman import KalmanParams, TiltKalman  # noqa: E402
from minseg_tilt.core.recordings import Recording, score  # noqa: E402
from minseg_tilt.core.smoother import smooth, within_two_sigma  # noqa: E402
import numpy as np  # noqa: E402
from peers import nominal_period, tilt_from_quat  # noqa: E402

OFFLINE = ('smoother', 'offline_vqf')


def offline_vqf_tilt(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """Run vqf.offlineVQF (6D, default parameters) at the nominal period; return tilt (rad)."""
    from vqf import offlineVQF
    out = offlineVQF(np.ascontiguousarray(gyro), np.ascontiguousarray(accel), None,
                     nominal_period(t))
    return tilt_from_quat(out['quat6D'])


def offline_report(recordings: list[Recording], real: list[str], causal: dict,
                   params_for: Callable[[Recording], KalmanParams]) -> tuple[str, dict]:
    """
    Return the offline rows as markdown and as a JSON-ready dict.

    ``causal`` is accuracy.py's scores[recording][estimator] (RMS deg) of the causal
    filters, ``real`` the names of the real recordings (the medians are over them),
    ``params_for`` the Kalman parameters accuracy.py gives the causal filter on a recording.
    """
    scores, coverage, seconds, samples = {}, {}, dict.fromkeys(OFFLINE, 0.0), 0
    for rec in recordings:
        start = time.perf_counter()
        smoothed = smooth(rec.t, rec.gyro, rec.accel, params_for(rec))
        middle = time.perf_counter()
        vqf = offline_vqf_tilt(rec.t, rec.gyro, rec.accel)
        seconds['smoother'] += middle - start
        seconds['offline_vqf'] += time.perf_counter() - middle
        samples += len(rec)
        scores[rec.name] = {'smoother': score(rec, smoothed.tilt), 'offline_vqf': score(rec, vqf)}
        coverage[rec.name] = within_two_sigma(smoothed, rec.truth, rec.score_mask())
        print(f'  {rec.name}: offline done', file=sys.stderr, flush=True)
    medians = {name: float(np.median([scores[r][name] for r in real])) for name in OFFLINE}
    causal_names = list(next(iter(causal.values())))
    causal_medians = {name: float(np.median([causal[r][name] for r in real]))
                      for name in causal_names}
    lines = ['| recording (offline) | smoother | within ±2σ | offline_vqf | kalman (causal) |',
             '| --- | ---: | ---: | ---: | ---: |']
    for rec, row in scores.items():
        lines.append(f'| {rec} | {row["smoother"]:.3f} | {coverage[rec]:.1%} | '
                     f'{row["offline_vqf"]:.3f} | {causal[rec]["kalman"]:.3f} |')
    lines.append(f'| **median (real)** | **{medians["smoother"]:.3f}** | '
                 f'{np.median([coverage[r] for r in real]):.1%} | '
                 f'**{medians["offline_vqf"]:.3f}** | **{causal_medians["kalman"]:.3f}** |')
    lines.append(f'| samples/s | {samples / seconds["smoother"] / 1e6:.2f} M | | '
                 f'{samples / seconds["offline_vqf"] / 1e6:.2f} M | |')
    worse = [r for r in real if scores[r]['smoother'] >= causal[r]['kalman']]
    best_causal = min(causal_medians, key=causal_medians.get)
    targets = [
        f'smoother median {medians["smoother"]:.3f}° < offline_vqf '
        f'{medians["offline_vqf"]:.3f}°: {_verdict(medians["smoother"] < medians["offline_vqf"])}',
        f'smoother median < every causal median (best: {best_causal} '
        f'{causal_medians[best_causal]:.3f}°): '
        f'{_verdict(medians["smoother"] < causal_medians[best_causal])}',
        f'smoother no worse than the causal kalman on any real recording: '
        f'{_verdict(not worse)}' + (f' (worse on {", ".join(worse)})' if worse else '')]
    text = '\n'.join(lines) + '\n\nOffline targets:\n' + '\n'.join(f'* {t}' for t in targets)
    return text + '\n', {
        'rms_deg': scores, 'within_two_sigma': coverage, 'median_real_deg': medians,
        'samples_per_s': {n: samples / seconds[n] for n in OFFLINE}, 'targets': targets}


def _verdict(met: bool) -> str:
    return 'met' if met else 'NOT met'


def synthetic_recording(hours: float, rate_hz: float, seed: int = 0) -> Recording:
    """
    Return a long synthetic recording: tilt swinging ±60° with 1 % of the samples clipped.

    Gyro white noise 0.01 rad/s and a 0.01 rad/s bias, accelerometer noise 0.05 m/s² and a
    0.3 m/s² 2 Hz shake; a few stamps jitter, one in 10⁵ samples is NaN.
    """
    rng = np.random.default_rng(seed)
    n = int(hours * 3600.0 * rate_hz)
    t = np.arange(n) / rate_hz + rng.normal(0.0, 0.05 / rate_hz, n)
    angle = 1.0 * np.sin(2 * math.pi * 0.05 * t) + 0.3 * np.sin(2 * math.pi * 0.71 * t)
    rate = (2 * math.pi * 0.05 * np.cos(2 * math.pi * 0.05 * t)
            + 0.3 * 2 * math.pi * 0.71 * np.cos(2 * math.pi * 0.71 * t))
    burst = (t % 100.0) < 1.0
    rate = np.where(burst, 6.0 * np.sign(rate), rate)   # beyond ±250 °/s: clipped below
    gyro = np.column_stack([rate, np.zeros(n), np.zeros(n)]) + 0.01
    gyro += rng.normal(0.0, 0.01, (n, 3))
    gyro = np.clip(gyro, -KalmanParams().gyro_full_scale, KalmanParams().gyro_full_scale)
    g = 9.80665
    accel = np.column_stack([np.zeros(n), g * np.sin(angle), g * np.cos(angle)])
    accel[:, 1] += 0.3 * np.sin(2 * math.pi * 2.0 * t)
    accel += rng.normal(0.0, 0.05, (n, 3))
    gyro[rng.integers(0, n, max(1, n // 100_000))] = np.nan
    return Recording('synthetic', t, gyro, accel, np.full(n, np.nan))


def main(argv: list[str] | None = None) -> int:
    """Time the smoother and the causal filter on a synthetic recording; print the figures."""
    parser = argparse.ArgumentParser(description='Time the smoother on a long recording.')
    parser.add_argument('--hours', type=float, default=1.0)
    parser.add_argument('--rate', type=float, default=1000.0, help='Hz')
    args = parser.parse_args(argv)
    rec = synthetic_recording(args.hours, args.rate)
    print(f'{len(rec)} samples ({args.hours:g} h at {args.rate:g} Hz)', flush=True)
    start = time.perf_counter()
    smoothed = smooth(rec.t, rec.gyro, rec.accel)
    elapsed = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f'smoother: {elapsed:.1f} s ({len(rec) / elapsed / 1e6:.2f} M samples/s), '
          f'{np.isfinite(smoothed.tilt).mean():.4%} of the samples estimated; '
          f'peak memory of the process {peak:.0f} MB', flush=True)
    start = time.perf_counter()
    TiltKalman.batch(rec.t, rec.gyro, rec.accel)
    print(f'causal Kalman batch alone, for comparison: {time.perf_counter() - start:.1f} s')
    return 0


if __name__ == '__main__':
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)
