"""
Accuracy benchmark: every minseg_tilt estimator and the published peers on recorded data.

Runs on every recording CSV under the data folder (bench/datasets.py: symlinked folders
followed, any letter case of .csv, names relative to the folder) and on the simulated lab
session, scores with the convention of shared/data/README.md (RMS of the wrapped tilt error,
degrees) and prints one table: recordings by estimators, then per estimator its median over
the real recordings, on how many it is the best, its worst recording and its batch
throughput. The peers that take one fixed sample time (VQF, ahrs' complementary) get the
median spacing of the stamps, and are scored again on the recording resampled to uniform
steps (the ``@uniform`` columns). Then the per-sample cost of TiltKalman.update beside the
complementary filter and VQF's update, and the batch throughput beside VQF's updateBatch,
measured in the same run (bench/speed.py). Writes accuracy.md, accuracy.json and the error
plot of the worst recording into --out.

Usage: ``./run bench accuracy [--out DIR] [--data DIR] [--sim-rate HZ]``.
"""

import argparse
import functools
import json
import math
from pathlib import Path
import sys
import time

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from datasets import DataError, is_uniform, load_all, nominal_period  # noqa: E402
from datasets import resampled, writable_folder  # noqa: E402
from minseg_tilt.core.estimators import AccelTilt, ComplementaryFilter  # noqa: E402
from minseg_tilt.core.estimators import EstimatorParams, GyroIntegrator  # noqa: E402
from minseg_tilt.core.kalman import KalmanParams, TiltKalman  # noqa: E402
from minseg_tilt.core.kalman import warm_up  # noqa: E402
from minseg_tilt.core.recordings import Recording, score, wrapped_error  # noqa: E402
from minseg_tilt.core.scaling import STANDARD_GRAVITY  # noqa: E402
from minseg_tilt.core.simulation import lab_session, SensorModel  # noqa: E402
from minseg_tilt.core.simulation import simulate, still_session  # noqa: E402
import numpy as np  # noqa: E402
from offline import offline_report  # noqa: E402
from peers import PEERS  # noqa: E402
import speed  # noqa: E402
import yaml  # noqa: E402

CONFIG = HERE.parent / 'config' / 'minseg_tilt.yaml'
SIM_PREFIX = 'sim/'
FIXED_STEP_PEERS = ('vqf', 'ahrs_complementary')   # one sample time for the whole recording
UNIFORM = '@uniform'


def shipped_config() -> dict:
    """Return the parameters config/minseg_tilt.yaml gives each estimator node."""
    config = yaml.safe_load(CONFIG.read_text())
    common = dict(config.get('/**', {}).get('ros__parameters', {}))

    def node(name: str) -> dict:
        return {**common, **config.get(name, {}).get('ros__parameters', {})}
    return {name: node(name) for name in (
        'gyro_estimator', 'accel_estimator', 'complementary_estimator', 'kalman_estimator')}


def _fields(cls, values: dict) -> dict:
    names = set(cls.__dataclass_fields__)
    return {k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v
            for k, v in values.items() if k in names}


MINSEG_ONLY = ('gyro_bias', 'accel_bias_y', 'accel_bias_z', 'gyro_full_scale')


def kalman_params(config: dict, rec: Recording) -> KalmanParams:
    """Return the parameters the causal ``kalman`` row runs with on ``rec``."""
    foreign = {} if rec.name.startswith(SIM_PREFIX) else dict.fromkeys(MINSEG_ONLY, 0.0)
    return KalmanParams(**_fields(KalmanParams, {**config['kalman_estimator'], **foreign}))


def estimators(config: dict, foreign: bool) -> dict:
    """
    Return name -> f(t, gyro, accel) for the minseg_tilt estimators with the shipped config.

    On a foreign IMU the MinSeg's own calibration (biases) and its ±250 °/s clipping level
    mean nothing: they are 0 there (0 full scale = no saturation check); the rest is as
    shipped.
    """
    def params(cls, node: str, **extra):
        values = dict(config[node])
        if foreign:
            values.update(dict.fromkeys(MINSEG_ONLY, 0.0))
        values.update(extra)
        return cls(**_fields(cls, values))

    lab = {node: params(EstimatorParams, node) for node in
           ('gyro_estimator', 'accel_estimator', 'complementary_estimator')}
    kalman = params(KalmanParams, 'kalman_estimator')
    options = params(EstimatorParams, 'complementary_estimator', time_constant=1.0,
                     accel_gating=True, saturation=True)
    return {
        'gyro': lambda t, g, a: GyroIntegrator.batch(t, g, a, lab['gyro_estimator']),
        'accel': lambda t, g, a: AccelTilt.batch(t, g, a, lab['accel_estimator']),
        'complementary': lambda t, g, a: ComplementaryFilter.batch(
            t, g, a, lab['complementary_estimator']),
        'compl_options': lambda t, g, a: ComplementaryFilter.batch(t, g, a, options),
        'kalman': lambda t, g, a: TiltKalman.batch(t, g, a, kalman),
    }


def sim_recordings(rate_hz: float) -> list[Recording]:
    """Return the simulated lab session and a still, offset-free session as recordings."""
    out = []
    for name, session, model in (
            ('lab_session', lab_session(), SensorModel()),
            ('still_noise_only', still_session(60.0, -math.pi / 2),
             SensorModel(accel_offset_counts=(0.0, 0.0, 0.0)))):
        sim = simulate(session, rate_hz, model)
        out.append(Recording(name=f'{SIM_PREFIX}{name}@{rate_hz:g}Hz', t=sim.t, gyro=sim.gyro,
                             accel=sim.accel, truth=sim.truth))
    return out


def optimal_bound_deg(model: SensorModel, rate_hz: float) -> float:
    """
    Return the steady-state Kalman tilt error (deg) for the simulator's own noise.

    Still sensor, bias known (a constant bias is learned exactly in the limit): the angle is
    a random walk driven by the gyro noise, θ(k) = θ(k−1) + Ts·ω(k), observed by θa with the
    accelerometer noise over g, both per-sample standard deviations as the sim draws them.
    """
    dt = 1.0 / rate_hz
    q = (model.gyro_noise_std(rate_hz, with_quantisation=True) * dt) ** 2
    r = (model.accel_noise_std(rate_hz, with_quantisation=True) / STANDARD_GRAVITY) ** 2
    prior = 0.5 * (q + math.sqrt(q * q + 4.0 * q * r))
    return math.degrees(math.sqrt(prior * r / (prior + r)))


def run(recordings: list[Recording], config: dict) -> tuple[dict, dict, dict]:
    """Return scores[rec][est], seconds[est], samples[est] and keep estimates for plots."""
    scores, seconds, samples, estimates = {}, {}, {}, {}
    warm_up()   # numba's compilation (or its cache load) is no part of the throughput
    for number, rec in enumerate(recordings, 1):
        foreign = not rec.name.startswith(SIM_PREFIX)
        table = {**estimators(config, foreign), **PEERS}
        scores[rec.name], estimates[rec.name] = {}, {}
        for name, f in table.items():
            start = time.perf_counter()
            angle = f(rec.t, rec.gyro, rec.accel)
            elapsed = time.perf_counter() - start
            seconds[name] = seconds.get(name, 0.0) + elapsed
            samples[name] = samples.get(name, 0) + len(rec)
            scores[rec.name][name] = score(rec, angle)
            estimates[rec.name][name] = angle
        uniform = resampled(rec)
        for name in FIXED_STEP_PEERS:
            scores[rec.name][name + UNIFORM] = score(
                uniform, PEERS[name](uniform.t, uniform.gyro, uniform.accel))
        print(f'  [{number}/{len(recordings)}] {rec.name}: done', file=sys.stderr, flush=True)
    throughput = {name: samples[name] / seconds[name] for name in seconds}
    return scores, throughput, estimates


def short_name(name: str, names: list[str]) -> str:
    """Return the fewest leading words of the recording's file stem that tell it apart."""
    words = name.rsplit('/', 1)[-1].split('_')
    stems = [other.rsplit('/', 1)[-1] for other in names if other != name]
    for count in range(1, len(words) + 1):
        prefix = '_'.join(words[:count])
        if not any(stem == prefix or stem.startswith(prefix + '_') for stem in stems):
            return prefix
    return name


def summary_rows(scores: dict, names: list[str], real: list[str]) -> dict:
    """Return per estimator its median, best count and worst recording over the real ones."""
    best = dict.fromkeys(names, 0)
    for rec in real:
        row = {n: scores[rec][n] for n in names if not n.endswith(UNIFORM)}
        best[min(row, key=row.get)] += 1
    rows = {}
    for n in names:
        values = {rec: scores[rec][n] for rec in real}
        worst = max(values, key=values.get)
        rows[n] = {'median': float(np.median(list(values.values()))), 'best': best[n],
                   'worst': values[worst], 'worst_recording': worst}
    return rows


def markdown_table(scores: dict, throughput: dict, real: list[str]) -> str:
    """Return the results as a markdown table (RMS deg; median over the real recordings)."""
    names = list(next(iter(scores.values())))
    lines = ['| recording | ' + ' | '.join(names) + ' |',
             '| --- |' + ' ---: |' * len(names)]
    for rec, row in scores.items():
        lines.append(f'| {rec} | ' + ' | '.join(f'{row[n]:.3f}' for n in names) + ' |')
    summary = summary_rows(scores, names, real)
    lines.append(f'| **median ({len(real)} real)** | '
                 + ' | '.join(f'**{summary[n]["median"]:.3f}**' for n in names) + ' |')
    lines.append('| best on (recordings) | ' + ' | '.join(
        '–' if n.endswith(UNIFORM) else str(summary[n]['best']) for n in names) + ' |')
    lines.append('| worst recording | ' + ' | '.join(
        f'{summary[n]["worst"]:.3f} ({short_name(summary[n]["worst_recording"], real)})'
        for n in names) + ' |')
    lines.append('| samples/s (batch) | ' + ' | '.join(
        _rate(throughput[n]) if n in throughput else '–' for n in names) + ' |')
    return '\n'.join(lines) + '\n'


def fixed_step_report(real: list[Recording], scores: dict) -> str:
    """Return what the fixed-step peers were given on each non-uniform recording, and its cost."""
    lines = []
    for rec in real:
        if is_uniform(rec.t):
            continue
        dt = np.diff(rec.t)
        period = nominal_period(rec.t)
        costs = ', '.join(f'{n} {scores[rec.name][n]:.3f}° on the stamps, '
                          f'{scores[rec.name][n + UNIFORM]:.3f}° resampled'
                          for n in FIXED_STEP_PEERS)
        lines.append(f'- {rec.name}: steps {dt.min() * 1e3:.1f}–{dt.max() * 1e3:.1f} ms, '
                     f'{int(np.sum(dt > 1.5 * period))} longer than 1.5× the median; given '
                     f'Ts = {period * 1e3:.3f} ms: {costs}')
    if not lines:
        return 'Every recording has uniform steps: the fixed-step peers lose nothing.\n'
    return ('Fixed-step peers (one Ts = the median spacing) on the recordings whose steps '
            'vary:\n' + '\n'.join(lines) + '\n')


def _rate(value: float) -> str:
    return f'{value / 1e6:.2f} M' if value >= 1e5 else f'{value / 1e3:.1f} k'


def plot_worst(rec: Recording, estimates: dict, path: Path) -> None:
    """Plot every estimator's error over time on one recording."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    mask = rec.score_mask()
    fig, ax = plt.subplots(figsize=(12, 5))
    for name, angle in estimates.items():
        if name in ('gyro', 'accel'):   # the lab's single-sensor baselines swamp the plot
            continue
        error = np.degrees(wrapped_error(angle, rec.truth))
        error[~mask] = np.nan
        ax.plot(rec.t, error, lw=0.7, label=name)
    ax.set_ylim(-10.0, 10.0)
    ax.set_xlabel('t (s)')
    ax.set_ylabel('tilt error (deg), scored samples')
    ax.set_title(f'{rec.name}: error over time (clipped to ±10°)')
    ax.grid(True)
    ax.legend(loc='upper right', ncol=4, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print the table and write the outputs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--data', type=Path, default=HERE.parents[1] / 'shared' / 'data')
    parser.add_argument('--out', type=Path, default=Path('out') / 'bench',
                        help='folder for the outputs (default out/bench, here)')
    parser.add_argument('--sim-rate', type=float, default=100.0, help='Hz')
    args = parser.parse_args(argv)
    if not (math.isfinite(args.sim_rate) and args.sim_rate > 0.0):
        print(f'accuracy: --sim-rate must be a positive rate in Hz, got {args.sim_rate}',
              file=sys.stderr)
        return 2
    try:
        real = load_all(args.data)
        writable_folder(args.out)
        config = shipped_config()
        sims = sim_recordings(args.sim_rate)
        scores, throughput, estimates = run(real + sims, config)
        costs = speed.measure(real)
        offline_text, offline = offline_report(
            real + sims, [rec.name for rec in real], scores,
            functools.partial(kalman_params, config))
    except DataError as error:
        print(f'accuracy: {error}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('accuracy: interrupted', file=sys.stderr)
        return 130
    real_names = [rec.name for rec in real]
    table = markdown_table(scores, throughput, real_names)
    bound = optimal_bound_deg(SensorModel(), args.sim_rate)
    still = next(name for name in scores if 'still_noise_only' in name)
    lab = next(name for name in scores if 'lab_session' in name)
    summary = (
        f"Optimal linear filter bound for the simulator's noise at {args.sim_rate:g} Hz "
        f'(steady-state Kalman, still sensor): {bound:.4f} deg; kalman on the still '
        f'noise-only session: {scores[still]["kalman"]:.4f} deg '
        f'({scores[still]["kalman"] / bound:.2f}x); on the lab session: '
        f'{scores[lab]["kalman"]:.4f} deg.\n')
    fixed = fixed_step_report(real, scores)
    cost_table = speed.markdown(costs)
    print(table)
    print(fixed)
    print(summary)
    print(cost_table)
    print(offline_text)
    peers = [n for n in scores[real_names[0]] if n.split('@')[0] in PEERS]
    worst_margin = {rec: scores[rec]['kalman'] - min(scores[rec][p] for p in peers)
                    for rec in real_names}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / 'accuracy.md').write_text(
        '\n'.join((table, fixed, summary, cost_table, offline_text)))
    names = list(scores[real_names[0]])
    (args.out / 'accuracy.json').write_text(json.dumps({
        'rms_deg': scores, 'samples_per_s': throughput,
        'summary_real': summary_rows(scores, names, real_names),
        'optimal_bound_deg': bound, 'sim_rate_hz': args.sim_rate,
        'kalman_minus_best_peer_deg': worst_margin, 'cost': costs, 'offline': offline},
        indent=2))
    worst = max(real_names, key=lambda name: scores[name]['kalman'])
    rec = next(r for r in real if r.name == worst)
    plot_worst(rec, estimates[worst], args.out / 'accuracy_worst.png')
    print(f'wrote {args.out}/accuracy.md, accuracy.json, accuracy_worst.png ({worst})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
