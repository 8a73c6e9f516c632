"""
The benchmarks' recordings: found under a folder as a user expects, loaded, resampled.

``discover`` walks the folder following symlinked folders (each real folder once, so a link
loop ends), takes ``.csv`` in any letter case, and names each recording by its path
relative to the folder without the suffix, so two files with the same folder name and stem
in different places stay distinct. Two files that would still get one name (``x.csv`` and
``x.CSV`` side by side) are refused. A problem is a ``DataError`` with a one-line message.
"""

import math
import os
from pathlib import Path

from minseg_tilt.core.recordings import load_recording, MOVEMENT_COLUMN, PITCH_COLUMN
from minseg_tilt.core.recordings import Recording, TRUTH_COLUMN
import numpy as np


class DataError(Exception):
    """A data folder or recording the benchmark cannot use (the message is one line)."""


def discover(folder: Path) -> list[tuple[str, Path]]:
    """Return (name, path) of every recording CSV under folder, sorted by name."""
    if not folder.is_dir():
        raise DataError(f'no such folder: {folder}')
    found: dict[str, Path] = {}
    seen_folders, seen_files = set(), set()
    for root, dirs, files in os.walk(folder, followlinks=True):
        real = os.path.realpath(root)
        if real in seen_folders:     # a link back to a folder already walked
            dirs[:] = []
            continue
        seen_folders.add(real)
        dirs.sort()
        for file in sorted(files):
            path = Path(root) / file
            if path.suffix.lower() != '.csv' or not path.is_file():
                continue
            real_file = os.path.realpath(path)
            if real_file in seen_files:   # the same file reached through a link
                continue
            seen_files.add(real_file)
            name = path.relative_to(folder).with_suffix('').as_posix()
            if name in found:
                raise DataError(f'two recordings would both be named {name}: '
                                f'{found[name]} and {path}; rename one')
            found[name] = path
    if not found:
        raise DataError(f'no recording (*.csv) under {folder}')
    return sorted(found.items())


def load_all(folder: Path) -> list[Recording]:
    """Return every recording under folder, loaded; DataError names a file it cannot read."""
    recordings = []
    for name, path in discover(folder):
        try:
            recordings.append(load_recording(path, name=name))
        except (OSError, ValueError) as error:
            reason = str(error).splitlines()[0] if str(error) else type(error).__name__
            reason = reason.removeprefix(f'{path}: ')
            raise DataError(f'cannot read {path}: {reason}') from None
        if len(recordings[-1]) < 2:
            raise DataError(f'{path}: fewer than two samples')
        if not recordings[-1].score_mask().any():
            raise DataError(f'{path}: no sample would be scored (no finite reference after '
                            'the first 2 s)')
    return recordings


def writable_folder(folder: Path) -> None:
    """Create folder if needed; DataError if it cannot be created or written to."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise DataError(f'cannot create {folder}: {error.strerror}') from None
    if not os.access(folder, os.W_OK):
        raise DataError(f'cannot write to {folder}')


def nominal_period(t: np.ndarray) -> float:
    """Return the median sample spacing (s): what a filter with one fixed Ts is given."""
    return float(np.median(np.diff(t)))


def is_uniform(t: np.ndarray, tolerance: float = 1e-3) -> bool:
    """Return True when every spacing is within tolerance (relative) of the median."""
    dt = np.diff(t)
    period = float(np.median(dt))
    return bool(np.all(np.abs(dt - period) <= tolerance * period))


def resampled(rec: Recording) -> Recording:
    """
    Return the recording on uniform steps of its median spacing (linear interpolation).

    Gyro, accelerometer and the reference tilt are interpolated (the tilt unwrapped first);
    the movement flag and the pitch are taken from the sample at or before each new stamp,
    so the scored samples stay the recording's own. A uniform recording is returned as is.
    """
    if is_uniform(rec.t):
        return rec
    period = nominal_period(rec.t)
    t = rec.t[0] + period * np.arange(int(math.floor((rec.t[-1] - rec.t[0]) / period)) + 1)

    def linear(values: np.ndarray) -> np.ndarray:
        return np.interp(t, rec.t, values)

    previous = np.clip(np.searchsorted(rec.t, t, side='right') - 1, 0, len(rec.t) - 1)
    truth = rec.truth.copy()
    finite = np.isfinite(truth)
    truth[finite] = np.unwrap(truth[finite])
    truth_new = linear(np.where(finite, truth, 0.0))
    truth_new[~finite[previous]] = np.nan
    columns = {'t_s': t, TRUTH_COLUMN: np.arctan2(np.sin(truth_new), np.cos(truth_new))}
    for key in (PITCH_COLUMN, MOVEMENT_COLUMN):
        if key in rec.columns:
            columns[key] = rec.columns[key][previous]
    return Recording(name=rec.name, t=t,
                     gyro=np.column_stack([linear(g) for g in rec.gyro.T]),
                     accel=np.column_stack([linear(a) for a in rec.accel.T]),
                     truth=columns[TRUTH_COLUMN], columns=columns)
