"""
How much of each filter's error a reference's own scale and lead can explain.

A reference angle is a measurement too. The Song recordings' encoder reads the angle to
about ±2 % of its scale and leads the IMU by about one sample (shared/data/README.md): on a
±90° sweep, 2 % of scale alone is an RMS of about 1°. This script fits each filter's tilt
error e (deg), over the scored samples of each recording under --data, as

    e ≈ s·θ + τ·ω + c

with θ the reference tilt (deg, unwrapped) and ω its rate (deg/s): s is the filter's scale
against the reference, τ its lead over it (s; negative where it lags), c an offset (deg).
The residual RMS is the part of the error that no scale, lead or offset of the reference
explains. The filters are the Kalman filter as shipped and the peers (bench/peers.py), the
fixed-step ones also on the recording resampled to uniform steps where its steps vary, as
bench/accuracy.py scores them. The table is printed; nothing is written.

Usage: ``.venv/bin/python bench/reference_fit.py [--data DIR] [--only TEXT]``.
"""

import argparse
from dataclasses import dataclass
from pathlib import Path
import sys

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import accuracy  # noqa: E402
from datasets import DataError, is_uniform, load_all, resampled  # noqa: E402
from minseg_tilt.core.kalman import TiltKalman  # noqa: E402
from minseg_tilt.core.recordings import Recording, wrapped_error  # noqa: E402
import numpy as np  # noqa: E402
from peers import PEERS  # noqa: E402


@dataclass(frozen=True)
class ReferenceFit:
    """One filter's error on one recording, split into the reference's terms and the rest."""

    rms: float        # deg, the whole error
    scale: float      # s (no unit), a fraction of the reference angle
    lead: float       # τ, s, over the reference (negative: the estimate lags it)
    offset: float     # c, deg
    residual: float   # deg, RMS of e − s·θ − τ·ω − c


def reference_fit(rec: Recording, estimate: np.ndarray) -> ReferenceFit:
    """Return the least-squares fit of the tilt error (estimate in rad) on rec's scored samples."""
    mask = rec.score_mask() & np.isfinite(estimate)
    if mask.sum() < 3:
        raise ValueError(f'{rec.name}: fewer than three scored samples with an estimate')
    error = np.degrees(wrapped_error(estimate[mask], rec.truth[mask]))
    finite = np.isfinite(rec.truth)   # the reference's angle and rate from all its samples
    theta, rate = np.full(len(rec.t), np.nan), np.full(len(rec.t), np.nan)
    theta[finite] = np.degrees(np.unwrap(rec.truth[finite]))
    rate[finite] = np.gradient(theta[finite], rec.t[finite])
    theta, rate = theta[mask], rate[mask]
    terms = np.column_stack([theta, rate, np.ones(len(theta))])
    (scale, lead, offset), *_ = np.linalg.lstsq(terms, error, rcond=None)
    rest = error - terms @ np.array([scale, lead, offset])
    return ReferenceFit(rms=float(np.sqrt(np.mean(error ** 2))), scale=float(scale),
                        lead=float(lead), offset=float(offset),
                        residual=float(np.sqrt(np.mean(rest ** 2))))


def filters(rec: Recording) -> dict:
    """Return name -> tilt estimate (rad) on rec for the shipped Kalman filter and the peers."""
    params = accuracy.kalman_params(accuracy.shipped_config(), rec)
    out = {'kalman': TiltKalman.batch(rec.t, rec.gyro, rec.accel, params)}
    out.update({name: f(rec.t, rec.gyro, rec.accel) for name, f in PEERS.items()})
    return out


def markdown(fits: dict) -> str:
    """Return fits[recording][filter] as a table, the best RMS and best residual in bold."""
    lines = ['| recording | filter | RMS ° | scale % | lead ms | offset ° | residual ° |',
             '| --- | --- | ---: | ---: | ---: | ---: | ---: |']
    for name, row in fits.items():
        best_rms = min(f.rms for f in row.values())
        best_rest = min(f.residual for f in row.values())
        for label, fit in row.items():
            rms = f'{fit.rms:.3f}'
            rest = f'{fit.residual:.3f}'
            lines.append(
                f'| {name} | {label} | {f"**{rms}**" if fit.rms == best_rms else rms} '
                f'| {100 * fit.scale:+.2f} | {1000 * fit.lead:+.1f} | {fit.offset:+.3f} '
                f'| {f"**{rest}**" if fit.residual == best_rest else rest} |')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Fit every filter's error on every recording and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--data', type=Path, default=HERE.parents[1] / 'shared' / 'data')
    parser.add_argument('--only', default='', help='only recordings whose name contains it')
    args = parser.parse_args(argv)
    try:
        recordings = [r for r in load_all(args.data) if args.only in r.name]
        if not recordings:
            print(f'reference_fit: no recording under {args.data} has {args.only!r} in its '
                  'name', file=sys.stderr)
            return 1
        fits = {}
        for number, rec in enumerate(recordings, 1):
            row = {label: reference_fit(rec, angle) for label, angle in filters(rec).items()}
            if not is_uniform(rec.t):
                uniform = resampled(rec)
                for label in accuracy.FIXED_STEP_PEERS:
                    row[label + accuracy.UNIFORM] = reference_fit(
                        uniform, PEERS[label](uniform.t, uniform.gyro, uniform.accel))
            fits[rec.name] = row
            print(f'  [{number}/{len(recordings)}] {rec.name}: done', file=sys.stderr,
                  flush=True)
    except (DataError, ValueError) as error:
        print(f'reference_fit: {error}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('reference_fit: interrupted', file=sys.stderr)
        return 130
    print(markdown(fits))
    return 0


if __name__ == '__main__':
    sys.exit(main())
