"""
Cross-validation of the Kalman filter's data-chosen defaults: held-out scores only.

A default that is not a physical value or a published one is chosen by a rule: "take the
candidate with the lowest median RMS on the training recordings" (ties, where candidates
differ only away from the middle recordings, go to the lowest mean). This script scores such
rules out of sample, over every recording under --data:

* leave-one-recording-out: for each recording, the rule picks on the other ones and the
  pick is scored on the one left out;
* leave-one-kind-out: the same with the recordings of one kind left out at a time
  (rotation, translation (BROAD's combined trial too), disturbed, Song).

A rule marked still-bound only considers candidates that keep the simulated still session
(bench/accuracy.py) within 10 % of the optimal bound, the issue's third target; that check
uses no recording. A rule marked smoother-bound only considers, in each fold, candidates
whose offline smoother (minseg_tilt.core.smoother, built on the filter with the same
parameters) is not worse than the filter itself on any training recording: the smoother's
promise, which a causal filter better than its smoother would break.

Each recording thus gets one held-out score per rule and scheme; the table shows their
median, on how many recordings the rule is the best against the peers, the worst
recording, and on how many it is worse than the best peer by more than 0.1° or 15 %
(the issue's target). The row ``shipped`` is the defaults as shipped: where a default was
itself picked by a rule on these recordings, that row is in sample, and the rule's rows
are its honest score. The value each rule picks on all recordings is printed too (that is
what a default chosen by the rule becomes), but its in-sample score is not.
The peers (bench/peers.py) are scored on the same recordings for the comparison, the
fixed-step ones (VQF, ahrs' complementary) also on the recordings resampled to uniform steps
(``@uniform``, as bench/accuracy.py does); "the best peer" is the best of all of these.

Usage: ``.venv/bin/python bench/crossval.py [--data DIR] [--out DIR]``.
"""

import argparse
import dataclasses
import itertools
import json
from pathlib import Path
import sys

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import accuracy  # noqa: E402
from datasets import DataError, load_all, resampled, writable_folder  # noqa: E402
from minseg_tilt.core.kalman import KalmanParams, TiltKalman, warm_up  # noqa: E402
from minseg_tilt.core.recordings import Recording, score  # noqa: E402
from minseg_tilt.core.smoother import smooth  # noqa: E402
import numpy as np  # noqa: E402
from peers import PEERS  # noqa: E402

# On a foreign IMU the MinSeg's ±250 °/s clipping level means nothing (as in accuracy.py).
BASE = KalmanParams(gyro_full_scale=0.0)
WALKS = (1e-6, 3e-6, 1e-5, 2e-5, 3e-5, 1e-4)
JOINT = {'accel_lowpass_time': (0.6, 1.2, 2.0), 'gyro_bias_walk': WALKS,
         'bias_follow_time': (0.0, 20.0, 60.0)}
SCALE = {'scale_correlation_time': (0.0, 3.0, 10.0, 30.0, 100.0)}
DRIFT = {'drift_noise_factor': (1.0, 3.0, 10.0, 30.0)}
GAINS = {'accel_gain_error': (0.0, 0.03)}   # off, or the MPU-6050 datasheet's tolerance
STILL, SMOOTHER = 'still-bound', 'smoother-bound'
# rule name -> (candidate grid, constraints): STILL, a candidate must keep the simulated
# still session within STILL_LIMIT of the optimal bound (the third target, checked
# before any recording is looked at); SMOOTHER, its smoother must not be worse than it on
# any training recording
RULES = {
    'shipped': ({}, ()),
    'lowpass': ({'accel_lowpass_time': (0.3, 0.6, 1.2, 2.0, 3.0, 4.5)}, ()),
    'lowpass+walk': ({'accel_lowpass_time': (0.6, 1.2, 2.0, 3.0), 'gyro_bias_walk': WALKS},
                     ()),
    'joint': (JOINT, ()),
    'joint, still-bound': (JOINT, (STILL,)),
    'scale': (SCALE, ()),
    'scale, still-bound, smoother-bound': (SCALE, (STILL, SMOOTHER)),
    'drift, still-bound, smoother-bound': (DRIFT, (STILL, SMOOTHER)),
    'gains, still-bound, smoother-bound': (GAINS, (STILL, SMOOTHER)),
}
STILL_LIMIT = 1.10
SIM_RATE = 100.0   # Hz, as bench/accuracy.py's default
MARGIN_DEG, MARGIN_FRACTION = 0.1, 0.15


def kind(name: str) -> str:
    """Return the kind of a recording from its name: rotation, translation, disturbed, song."""
    lower = name.lower()
    if 'song' in lower:
        return 'song'
    if 'disturbed' in lower and 'undisturbed' not in lower:
        return 'disturbed'
    if 'translation' in lower or 'combined' in lower:
        return 'translation'
    return 'rotation'


def candidates(grid: dict) -> list[dict]:
    """Return every combination of the grid's values as keyword dicts."""
    keys = list(grid)
    return [dict(zip(keys, values)) for values in itertools.product(*grid.values())]


def score_matrix(recordings: list[Recording], options: list[dict]) -> np.ndarray:
    """Return RMS (deg) of the Kalman filter with each option (rows) on each recording."""
    out = np.empty((len(options), len(recordings)))
    for i, option in enumerate(options):
        params = dataclasses.replace(BASE, **option)
        for j, rec in enumerate(recordings):
            out[i, j] = score(rec, TiltKalman.batch(rec.t, rec.gyro, rec.accel, params))
    return out


def smoother_kept(recordings: list[Recording], options: list[dict]) -> np.ndarray:
    """Return, for each option (rows) and recording, whether its smoother is no worse."""
    out = np.empty((len(options), len(recordings)), bool)
    for i, option in enumerate(options):
        params = dataclasses.replace(BASE, **option)
        for j, rec in enumerate(recordings):
            smoothed = smooth(rec.t, rec.gyro, rec.accel, params)
            out[i, j] = score(rec, smoothed.tilt) <= score(rec, smoothed.forward)
    return out


def still_ratios(options: list[dict]) -> np.ndarray:
    """Return the still simulated session's RMS over the optimal bound for each option."""
    config = accuracy.shipped_config()['kalman_estimator']
    shipped = KalmanParams(**accuracy._fields(KalmanParams, config))
    still = accuracy.sim_recordings(SIM_RATE)[1]
    bound = accuracy.optimal_bound_deg(accuracy.SensorModel(), SIM_RATE)
    return np.array([score(still, TiltKalman.batch(
        still.t, still.gyro, still.accel, dataclasses.replace(shipped, **option))) / bound
        for option in options])


def held_out(matrix: np.ndarray, folds: list[np.ndarray],
             allowed: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """
    Return each recording's held-out score and the option picked for each fold.

    ``folds`` are boolean masks of the recordings left out; ``allowed`` (options ×
    recordings) says where an option meets the rule's constraints. The rule picks, among
    the options allowed on every training recording, the one with the lowest median over
    them (:func:`pick`).
    """
    scores = np.full(matrix.shape[1], np.nan)
    picks = []
    for out in folds:
        choice = pick(matrix[:, ~out], allowed[:, ~out])
        scores[out] = matrix[choice, out]
        picks.append(choice)
    return scores, picks


def pick(matrix: np.ndarray, allowed: np.ndarray) -> int:
    """
    Return the option (row) with the lowest median over the recordings (columns).

    Only options allowed on every recording count. Options whose medians tie (the middle
    recordings are the same, as when an option changes only recordings away from the
    middle) are told apart by their mean, so the pick does not depend on the order the
    candidates are listed in.
    """
    ok = allowed.all(axis=1)
    medians = np.where(ok, np.median(matrix, axis=1), np.inf)
    means = np.where(ok, np.mean(matrix, axis=1), np.inf)
    return int(np.lexsort((means, medians))[0])


def is_worse(value: float, best: float) -> bool:
    """Return True when value is worse than best by more than 0.1° or 15 %, the larger."""
    return value - best > max(MARGIN_DEG, MARGIN_FRACTION * best)


def summary(scores: np.ndarray, peer_scores: dict, names: list[str]) -> dict:
    """Return median, best count, worst recording and target misses of one score vector."""
    best_peer = np.min(np.array(list(peer_scores.values())), axis=0)
    worst = int(np.argmax(scores))
    return {'median': float(np.median(scores)),
            'best_on': int(np.sum(scores < best_peer)),
            'worst': float(scores[worst]), 'worst_recording': names[worst],
            'misses': [names[j] for j in range(len(names)) if is_worse(scores[j], best_peer[j])]}


def main(argv: list[str] | None = None) -> int:
    """Score every rule out of sample and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--data', type=Path, default=HERE.parents[1] / 'shared' / 'data')
    parser.add_argument('--out', type=Path, default=HERE.parent / 'out' / 'bench')
    args = parser.parse_args(argv)
    try:
        recordings = load_all(args.data)
        writable_folder(args.out)
        names = [rec.name for rec in recordings]
        kinds = [kind(name) for name in names]
        if len(set(kinds)) < 2:
            print('crossval: needs recordings of at least two kinds', file=sys.stderr)
            return 1
        return _run(args, recordings, names, kinds)
    except DataError as error:
        print(f'crossval: {error}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('crossval: interrupted', file=sys.stderr)
        return 130


def _run(args, recordings: list[Recording], names: list[str], kinds: list[str]) -> int:
    warm_up()
    peer_scores = {}
    for name, f in PEERS.items():
        print(f'  peer {name} on {len(recordings)} recordings', file=sys.stderr, flush=True)
        peer_scores[name] = np.array([score(r, f(r.t, r.gyro, r.accel)) for r in recordings])
    # the fixed-step peers also on uniform steps, as bench/accuracy.py scores them
    uniform = [resampled(r) for r in recordings]
    for name in accuracy.FIXED_STEP_PEERS:
        peer_scores[name + accuracy.UNIFORM] = np.array([
            score(u, PEERS[name](u.t, u.gyro, u.accel)) for u in uniform])
    n = len(recordings)
    schemes = {
        'leave-one-recording-out': [np.arange(n) == j for j in range(n)],
        'leave-one-kind-out': [np.array([k == held for k in kinds])
                               for held in sorted(set(kinds))],
    }
    results, rows = {}, []
    for rule, (grid, constraints) in RULES.items():
        options = candidates(grid)
        print(f'  rule {rule}: {len(options)} candidates', file=sys.stderr, flush=True)
        matrix = score_matrix(recordings, options)
        ratios = still_ratios(options)
        allowed = np.ones(matrix.shape, bool)
        if STILL in constraints:
            allowed &= (ratios <= STILL_LIMIT)[:, None]
        if SMOOTHER in constraints:
            allowed &= smoother_kept(recordings, options)
        if not allowed.all(axis=1).any():
            print(f'crossval: rule {rule}: no candidate meets {", ".join(constraints)} on '
                  'every recording', file=sys.stderr)
            return 1
        all_index = pick(matrix, allowed)
        results[rule] = {'picked_on_all': options[all_index],
                         'still_ratio_of_pick': float(ratios[all_index])}
        for scheme, folds in schemes.items():
            scores, picks = held_out(matrix, folds, allowed)
            row = summary(scores, peer_scores, names)
            row['picks'] = [options[p] for p in picks]
            row['held_out_rms_deg'] = dict(zip(names, scores.tolist()))
            results[rule][scheme] = row
            if rule != 'shipped':
                rows.append((f'kalman, rule `{rule}`, {scheme}', row))
            elif scheme == 'leave-one-recording-out':   # nothing fitted: one row
                rows.append(('kalman as shipped (in sample where a default was picked here)',
                             row))
    for name, values in peer_scores.items():
        base = name.split(accuracy.UNIFORM)[0]
        others = {k: v for k, v in peer_scores.items() if k.split(accuracy.UNIFORM)[0] != base}
        rows.append((name, summary(values, others | {'kalman': np.full(n, np.inf)}, names)))
    table = markdown(rows, results, len(recordings), kinds)
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / 'crossval.md').write_text(table)
    (args.out / 'crossval.json').write_text(json.dumps({
        'rules': {r: {'grid': g, 'constraints': list(b)} for r, (g, b) in RULES.items()},
        'kinds': dict(zip(names, kinds)), 'results': results,
        'peers_rms_deg': {k: dict(zip(names, v.tolist())) for k, v in peer_scores.items()}},
        indent=2))
    print(f'wrote {args.out}/crossval.md, crossval.json')
    return 0


def markdown(rows: list, results: dict, count: int, kinds: list[str]) -> str:
    """Return the held-out table and the picks as markdown."""
    tally = ', '.join(f'{k} {kinds.count(k)}' for k in sorted(set(kinds)))
    lines = [f'Held-out scores on {count} recordings ({tally}); peers with their defaults, '
             'on the same recordings (nothing fitted).', '',
             '| filter / rule | median RMS (°) | best on | worst (°) | worse than the best '
             'peer by > max(0.1°, 15 %) |', '| --- | ---: | ---: | --- | --- |']
    for label, row in rows:
        misses = ', '.join(name.rsplit('/', 1)[-1][:18] for name in row['misses']) or 'none'
        lines.append(f'| {label} | {row["median"]:.3f} | {row["best_on"]} | '
                     f'{row["worst"]:.3f} ({row["worst_recording"].rsplit("/", 1)[-1][:18]}) '
                     f'| {len(row["misses"])}: {misses} |')
    lines += ['', '"best on": recordings where the row beats every peer (for a peer: every '
              'other peer).', '', 'Picks (what each rule chooses; per fold of '
              'leave-one-kind-out, and on all recordings):', '']
    for rule, result in results.items():
        if rule == 'shipped':
            continue
        folds = '; '.join(f'{held} out: {_option(p)}' for held, p in zip(
            sorted(set(kinds)), result['leave-one-kind-out']['picks']))
        lines.append(f'- `{rule}`: on all {count}: {_option(result["picked_on_all"])} '
                     f'(still session {result["still_ratio_of_pick"]:.2f}x the bound); '
                     f'leave-one-kind-out folds: {folds}')
    return '\n'.join(lines) + '\n'


def _option(option: dict) -> str:
    return ', '.join(f'{k} = {v:g}' for k, v in option.items()) or 'defaults'


if __name__ == '__main__':
    sys.exit(main())
