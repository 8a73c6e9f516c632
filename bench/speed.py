"""
What the Kalman filter costs beside the lab's filter and VQF, measured in one process.

Per sample: ``TiltKalman.update``, ``ComplementaryFilter.update`` and VQF's C++ ``update``
(through its Python binding) on the same samples, each called from a Python loop as a node
calls it; the best of several repeats, in µs per sample. Batch: ``TiltKalman.batch`` and
VQF's ``updateBatch`` on every recording, the best of several repeats of each, in samples
per second over all of them. Used by bench/accuracy.py.
"""

import time

from minseg_tilt.core.compiled import COMPILED
from minseg_tilt.core.estimators import ComplementaryFilter
from minseg_tilt.core.kalman import TiltKalman, warm_up
from minseg_tilt.core.recordings import Recording
import numpy as np

PER_SAMPLE = 20000   # samples of the per-sample loops
REPEATS = 3


def _per_sample_us(make, t: list, gyro: list, accel: list) -> float:
    best = float('inf')
    for _ in range(REPEATS):
        f = make()
        update = f.update
        start = time.perf_counter()
        for sample in zip(t, gyro, accel):
            update(*sample)
        best = min(best, time.perf_counter() - start)
    return best / len(t) * 1e6


def _vqf_per_sample_us(period: float, gyro: np.ndarray, accel: np.ndarray) -> float:
    from vqf import VQF
    best = float('inf')
    for _ in range(REPEATS):
        f = VQF(period)
        update = f.update
        start = time.perf_counter()
        for g, a in zip(gyro, accel):
            update(g, a)
        best = min(best, time.perf_counter() - start)
    return best / len(gyro) * 1e6


def _best_seconds(call) -> float:
    best = float('inf')
    for _ in range(REPEATS):
        start = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - start)
    return best


def measure(recordings: list[Recording]) -> dict:
    """Return the per-sample costs (µs) and batch rates (samples/s) on the recordings."""
    from vqf import VQF
    warm_up()
    rec = max(recordings, key=len)
    k = slice(0, min(PER_SAMPLE, len(rec)))
    t, gyro, accel = rec.t[k].tolist(), rec.gyro[k].tolist(), rec.accel[k].tolist()
    period = float(np.median(np.diff(rec.t)))
    per_sample = {
        'kalman': _per_sample_us(TiltKalman, t, gyro, accel),
        'complementary': _per_sample_us(ComplementaryFilter, t, gyro, accel),
        'vqf': _vqf_per_sample_us(period, np.ascontiguousarray(rec.gyro[k]),
                                  np.ascontiguousarray(rec.accel[k])),
    }
    seconds = {'kalman': 0.0, 'vqf': 0.0}
    samples = sum(len(r) for r in recordings)
    for r in recordings:
        g, a = np.ascontiguousarray(r.gyro), np.ascontiguousarray(r.accel)
        r_period = float(np.median(np.diff(r.t)))
        seconds['kalman'] += _best_seconds(lambda: TiltKalman.batch(r.t, g, a))
        seconds['vqf'] += _best_seconds(lambda: VQF(r_period).updateBatch(g, a))
    return {'per_sample_us': per_sample, 'per_sample_recording': rec.name,
            'per_sample_count': k.stop,
            'batch_samples_per_s': {n: samples / s for n, s in seconds.items()},
            'batch_samples': samples, 'compiled': COMPILED}


def markdown(costs: dict) -> str:
    """Return the measured costs as a short markdown table."""
    us, rate = costs['per_sample_us'], costs['batch_samples_per_s']
    kernel = 'numba-compiled kernel' if costs['compiled'] else 'plain Python (numba missing)'
    return (f'Cost, best of {REPEATS} ({kernel}; per sample: {costs["per_sample_count"]} '
            f'samples of {costs["per_sample_recording"]} in a Python loop; batch: all '
            f'{costs["batch_samples"]} recorded samples):\n\n'
            '| | kalman | complementary | vqf |\n| --- | ---: | ---: | ---: |\n'
            f'| update, µs/sample | {us["kalman"]:.2f} | {us["complementary"]:.2f} | '
            f'{us["vqf"]:.2f} |\n'
            f'| batch, M samples/s | {rate["kalman"] / 1e6:.2f} | – | '
            f'{rate["vqf"] / 1e6:.2f} |\n')
