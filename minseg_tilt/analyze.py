"""
``analyze``: the lab's measurement table and plots from a rosbag2 or a recording CSV.

Reads ``imu/data_raw``, ``tilt/truth`` and the recorded ``tilt/*`` estimates from a bag
(mcap or sqlite3, via ``rosbags``), or a CSV in the column format of the shared data README
(``--csv``), and reports with :mod:`minseg_tilt.core.analysis`: gyro bias and noise over the
still parts, time to drift 1°, accelerometer offsets, each estimator's RMS error against the
truth and against the offline smoother's tilt (the smoothed reference, the only score a bag
without truth has, labelled so everywhere), recorded against replayed estimates, and an
alpha sweep. Plots and an aligned CSV go to ``--out``; ``--json`` prints the report as one
JSON object.
"""

import argparse
import dataclasses
import json
import math
import os
import pathlib
import sys
from typing import Callable, TextIO

from minseg_tilt.bag_recovery import (describe, pending, recover, RecoveryError,
                                      SIDE_FILES, storage_files)
from minseg_tilt.core.analysis import (Analysis, analyze, ESTIMATORS, make_params,
                                       params_from_ros_yaml, published_on_samples,
                                       REFERENCE_LABEL, SessionData)
from minseg_tilt.core.recordings import (ACCEL_COLUMNS, GYRO_COLUMNS, load_recording,
                                         MOVEMENT_COLUMN, PITCH_COLUMN, TRUTH_COLUMN,
                                         wrapped_error)
from minseg_tilt.core.scaling import (accel_counts_per_m_s2, ACCEL_FULL_SCALES_G,
                                      gyro_counts_per_rad_s, GYRO_FULL_SCALES_DPS)
from minseg_tilt.core.stamps import unusable_stamps
import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
from scipy import signal
import yaml

IMU_TOPIC = '/imu/data_raw'
IMU_TYPE = 'sensor_msgs/msg/Imu'
TRUTH_TOPIC = '/tilt/truth'
TILT_PREFIX = '/tilt/'
BAG_SUFFIXES = ('.mcap', '.db3')
ORDER_WINDOW = 51    # samples of the running median in align_by_order
MAX_ORDER_LAG = 0.25  # s between the receive times of two messages matched by order
DEFAULT_ALPHAS = ()


class InputError(Exception):
    """The input cannot be analysed; the message names what is wrong."""


def _stamp_seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9  # as minseg_tilt.estimator_node.seconds


def align_by_order(reference_ns: np.ndarray, times_ns: np.ndarray, values: np.ndarray
                   ) -> np.ndarray:
    """
    Return the values of a one-per-sample stream matched to the samples (NaN where none).

    Both streams come one message per sample (the sim publishes the truth of each sample it
    writes), so sample i takes value i + offset, the offset being the running median over
    ORDER_WINDOW samples of (index of the value received nearest in time − i): receive-time
    jitter does not mismatch a sample, and a message lost on the way shifts the offset
    after it (the samples next to the shift get no value). A match received more than
    MAX_ORDER_LAG s apart is dropped.
    """
    out = np.full(len(reference_ns), np.nan)
    if len(times_ns) == 0 or len(reference_ns) == 0:
        return out
    right = np.clip(np.searchsorted(times_ns, reference_ns), 0, len(times_ns) - 1)
    left = np.clip(right - 1, 0, len(times_ns) - 1)
    nearest = np.where(np.abs(times_ns[left] - reference_ns)
                       <= np.abs(times_ns[right] - reference_ns), left, right)
    index = np.arange(len(reference_ns))
    kernel = min(ORDER_WINDOW, len(index) - (1 - len(index) % 2))
    offset = np.rint(signal.medfilt((nearest - index).astype(float), kernel)).astype(int)
    matched = index + offset
    # next to a change of offset (a lost message) the order is ambiguous: no match there
    steps = np.flatnonzero(np.diff(offset)) + 1
    ambiguous = np.zeros(len(index), dtype=bool)
    for step in steps:
        ambiguous[max(0, step - 2):step + 2] = True
    inside = (matched >= 0) & (matched < len(times_ns))
    inside &= ~ambiguous
    close = np.zeros(len(reference_ns), dtype=bool)
    lag = np.abs(times_ns[matched[inside]] - reference_ns[inside])
    close[inside] = lag <= MAX_ORDER_LAG * 1e9
    out[close] = values[matched[close]]
    return out


def read_bag(path: pathlib.Path, imu_topic: str = IMU_TOPIC,
             truth_topic: str = TRUTH_TOPIC, warn: Callable[[str], None] | None = None
             ) -> SessionData:
    """
    Return the session in a rosbag2 folder (or a single .mcap/.db3 file).

    A bag a crash or a cut left (no metadata.yaml, an .mcap without its summary, a .db3
    whose last transaction never committed) is read to its last complete message
    (:mod:`minseg_tilt.bag_recovery`) and ``warn`` (default: a line on stderr) says so;
    so it does when the IMU's header stamps are unusable and the receive times stand in.
    The truth (std_msgs/Float64, no stamp) is matched to the IMU samples one for one, by
    receive order (:func:`align_by_order`). Raise InputError naming what is wrong.
    """
    warn = warn or _warn
    if not path.exists():
        raise InputError(f'{path}: no such file or folder')
    typestore = get_typestore(Stores.ROS2_JAZZY)
    if _intact(path):
        try:
            with AnyReader([path], default_typestore=typestore) as reader:
                topics = {c.topic: c.msgtype for c in reader.connections}
                wanted = [c for c in reader.connections
                          if _wanted(c.topic, c.msgtype, imu_topic)]
                messages = [(c.topic, c.msgtype, received_ns, raw)
                            for c, received_ns, raw in reader.messages(connections=wanted)]
                listed = sum(c.msgcount for c in wanted)
        except Exception as error:  # noqa: BLE001 - a damaged bag is recovered below
            topics, messages = _recovered(path, imu_topic, 'an incomplete bag', warn, error)
        else:
            if len(messages) < listed:  # rosbags misses some files ros2 bag wrote
                topics, messages = _recovered(
                    path, imu_topic, f'rosbags read {len(messages)} of the {listed} messages '
                    'the bag lists; read from its storage files instead', warn)
    else:
        unclosed = (' without metadata.yaml' if path.is_dir()
                    and not (path / 'metadata.yaml').exists() else ' (its SQLite -journal '
                    'or -wal beside it)')
        topics, messages = _recovered(path, imu_topic, 'an incomplete bag' + unclosed, warn)
    if topics.get(imu_topic, IMU_TYPE) != IMU_TYPE:
        raise InputError(f'{path}: {imu_topic} is a {topics[imu_topic]}, not a {IMU_TYPE}')
    if imu_topic not in topics:
        raise InputError(
            f'{path}: no {imu_topic} topic to replay; the bag has '
            + (', '.join(f'{t} ({m})' for t, m in sorted(topics.items())) or 'no topics'))
    imu_rows, tilt = [], {}
    try:
        for topic, msgtype, received_ns, raw in messages:
            msg = typestore.deserialize_cdr(raw, msgtype)
            if topic == imu_topic:
                w, a = msg.angular_velocity, msg.linear_acceleration
                imu_rows.append((received_ns, _stamp_seconds(msg.header.stamp),
                                 w.x, w.y, w.z, a.x, a.y, a.z))
            else:
                tilt.setdefault(topic, []).append((received_ns, msg.data))
    except Exception as error:  # noqa: BLE001 - a message that does not decode
        raise InputError(f'{path}: cannot decode a {topic} message ({type(error).__name__}: '
                         f'{error})') from None
    if not imu_rows:
        raise InputError(f'{path}: {imu_topic} has no messages')
    rows = np.array(imu_rows, dtype=float)
    received = np.array([row[0] for row in imu_rows], dtype=np.int64)
    t = rows[:, 1]
    problem = unusable_stamps(t)
    if problem:
        t = received * 1e-9
        warn(f'{path}: the {imu_topic} header stamps are unusable ({problem}); using the '
             f'receive times instead ({t[-1] - t[0]:.2f} s)')
    truth = np.full(len(rows), np.nan)
    if truth_topic in tilt:
        stamps = np.array([r for r, _ in tilt[truth_topic]], dtype=np.int64)
        values = np.array([v for _, v in tilt[truth_topic]], dtype=float)
        truth = align_by_order(received, stamps, values)
    recorded = {topic[len(TILT_PREFIX):]: np.array([v for _, v in series], dtype=float)
                for topic, series in tilt.items() if topic != truth_topic}
    return SessionData(source=str(path), t=t, gyro=rows[:, 2:5], accel=rows[:, 5:8],
                       truth=truth, recorded=recorded)


def _warn(text: str) -> None:
    print(f'analyze: {text}', file=sys.stderr)


def _wanted(topic: str, msgtype: str, imu_topic: str) -> bool:
    return topic == imu_topic or (topic.startswith(TILT_PREFIX)
                                  and msgtype == 'std_msgs/msg/Float64')


def _intact(path: pathlib.Path) -> bool:
    """Return whether the bag looks closed: a folder's metadata.yaml, no -journal or -wal."""
    storage = storage_files(path) if path.is_dir() else [path]
    if path.is_dir() and storage and not (path / 'metadata.yaml').exists():
        return False
    return not any(pending(f, side) for f in storage for side in SIDE_FILES)


def _recovered(path: pathlib.Path, imu_topic: str, why: str, warn,
               error: Exception | None = None) -> tuple[dict, list]:
    """Return the topics and wanted messages in the storage files; warn ``why``, one line."""
    looks_like_bag = (bool(storage_files(path)) or (path / 'metadata.yaml').is_file()
                      if path.is_dir() else path.suffix in BAG_SUFFIXES)
    try:
        recoveries = recover(path, lambda t: _wanted(t.name, t.msgtype, imu_topic))
    except RecoveryError as reason:
        if not looks_like_bag:
            raise InputError(f'{path}: cannot read the bag: not a rosbag2 (a folder with '
                             'metadata.yaml, or an .mcap or .db3 file)') from None
        detail = f' ({type(error).__name__}: {error})' if error is not None else ''
        raise InputError(f'{path}: cannot read the bag: the bag is truncated or corrupt and '
                         f'{reason}{detail}') from None
    warn(f'{path}: {why}: {describe(recoveries)}')
    topics = {t.name: t.msgtype for r in recoveries for t in r.topics}
    messages = [(m.topic.name, m.topic.msgtype, m.log_time_ns, m.data)
                for r in recoveries for m in r.messages]
    return topics, messages


def read_csv(path: pathlib.Path) -> SessionData:
    """Return the session in a recording CSV (shared data README format)."""
    try:
        recording = load_recording(path)
    except (OSError, ValueError) as error:
        raise InputError(f'{path}: cannot read the recording: {error}') from None
    return SessionData(source=str(path), t=recording.t, gyro=recording.gyro,
                       accel=recording.accel, truth=recording.truth,
                       pitch=recording.columns.get(PITCH_COLUMN),
                       movement=recording.columns.get(MOVEMENT_COLUMN))


def parse_value(text: str) -> object:
    """Return a ``-p name:=value`` value as YAML reads it (1.0 float, 1 int, true bool)."""
    return yaml.safe_load(text)


def estimator_params(options: argparse.Namespace) -> tuple[dict, str]:
    """Return each estimator's parameters and a phrase saying where they came from."""
    values = {name: {} for name in ESTIMATORS}
    sources = []
    for params_file in options.params_file:
        try:
            document = yaml.safe_load(pathlib.Path(params_file).read_text()) or {}
        except (OSError, yaml.YAMLError) as error:
            raise InputError(f'{params_file}: cannot read the params file: {error}')
        if not isinstance(document, dict):
            raise InputError(f'{params_file}: not a ROS params file')
        for name, section in params_from_ros_yaml(document).items():
            values[name].update(section)  # a later file overrides, as ROS applies them
        sources.append(f'--params-file {params_file}')
    overrides = {}
    for item in options.param:
        name, sep, text = item.partition(':=')
        if not sep:
            raise InputError(f'-p {item}: write -p name:=value')
        overrides[name] = parse_value(text)
    if overrides:
        sources.append('-p ' + ' -p '.join(f'{k}:={v}' for k, v in overrides.items()))
    params = {}
    for name in ESTIMATORS:
        merged = {**values[name], **overrides}
        merged = {k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                  for k, v in merged.items()}
        try:
            params[name] = make_params(name, merged)
        except (TypeError, ValueError) as error:
            raise InputError(f'{ESTIMATORS[name][2]}: {error}') from None
    return params, ' and '.join(sources) or "the estimators' defaults"


@dataclasses.dataclass(frozen=True)
class Row:
    """One line of the measurement table."""

    quantity: str
    value: float
    unit: str
    counts: float | None = None
    lab: str = ''


def _finite_or_none(value):
    return value if isinstance(value, (int, float)) and math.isfinite(value) else None


def measurement_rows(result: Analysis, gyro_scale: float, accel_scale: float) -> list[Row]:
    """Return the lab's measurement table: units of the parameters and raw counts."""
    still, d = result.still, result.drift
    gyro_bias = result.params['gyro'].gyro_bias
    rows = [Row('still time', still.duration, 's', None, f'{len(still.segments)} parts')]
    for k, axis in enumerate('xyz'):
        rows.append(Row(f'gyro bias {axis}', still.gyro_bias[k], 'rad/s',
                        still.gyro_bias[k] * gyro_scale, 'Task 2'))
    for k, axis in enumerate('xyz'):
        rows.append(Row(f'gyro noise {axis} (1 sigma)', still.gyro_noise[k], 'rad/s',
                        still.gyro_noise[k] * gyro_scale, 'Task 3'))
    rows += [
        Row('gyro drift rate (no bias compensation)', math.degrees(d.rate), 'deg/s', None,
            'Task 5'),
        Row('time to drift 1 deg, 1 deg / bias', d.time_to_1deg, 's', None, 'Task 5'),
        Row('time to drift 1 deg, measured', d.measured_time, 's', None, 'Task 5'),
        Row(f'time to drift 1 deg with gyro_bias {gyro_bias:.6g} rad/s', d.residual_time, 's',
            None, 'Task 5')]
    offset_y, offset_z, flat_parts = result.offsets
    flat = f'Task 11, {flat_parts} flat parts'
    rows += [Row('accel offset y (a_y - 0, flat)', offset_y, 'm/s^2', offset_y * accel_scale,
                 flat),
             Row('accel offset z (a_z - g, flat)', offset_z, 'm/s^2', offset_z * accel_scale,
                 flat)]
    for k, axis in enumerate('xyz'):
        rows.append(Row(f'accel noise {axis} (1 sigma)', still.accel_noise[k], 'm/s^2',
                        still.accel_noise[k] * accel_scale, 'Task 3'))
    tasks = {'gyro': 'Tasks 5, 6', 'accel': 'Tasks 6, 8', 'complementary': 'Task 10',
             'kalman': 'beyond the lab'}
    reference = result.reference
    if result.has_truth:
        for name, value in result.rms_deg.items():
            rows.append(Row(f'RMS error {name} (replayed)', value, 'deg', None, tasks[name]))
        for name, value in result.recorded_rms_deg.items():
            rows.append(Row(f'RMS error {name} (recorded)', value, 'deg', None,
                            tasks.get(name, '')))
        rows += [Row('RMS error smoothed (offline)', reference.rms_deg, 'deg', None,
                     'the reference against the truth'),
                 Row('smoothed error within +-2 sigma', reference.within_two_sigma, '', None,
                     'about 0.95 when sigma is honest')]
    rows.append(Row('smoothed reference RMS sigma', reference.rms_std_deg, 'deg', None,
                    'how far to trust the reference'))
    for name, value in result.reference_rms_deg.items():
        rows.append(Row(f'RMS error {name} vs smoothed ref', value, 'deg', None,
                        f'{tasks[name]}; not a measured truth'))
    for point in result.sweep:
        tau = f'Task 10, tau {point.time_constant:.3g} s'
        if result.has_truth:
            rows.append(Row(f'RMS error complementary, alpha {point.alpha:g}', point.rms_deg,
                            'deg', None, tau))
        rows.append(Row(f'RMS error compl., alpha {point.alpha:g} vs smoothed ref',
                        point.reference_rms_deg, 'deg', None, f'{tau}; not a measured truth'))
    return rows


def _against(result: Analysis) -> str:
    return 'against the truth' if result.has_truth else REFERENCE_LABEL


def _format(value: float | None, width: int = 12) -> str:
    if value is None:
        return ' ' * width
    if not math.isfinite(value):
        return f'{"n/a" if math.isnan(value) else "never":>{width}}'
    return f'{value:>{width}.6g}'


def table_text(result: Analysis, rows: list[Row], params_from: str) -> str:
    """Return the report as text: header, measurement table, agreement, best alpha."""
    data = result.data
    duration = float(data.t[-1] - data.t[0]) if len(data.t) else 0.0
    lines = [f'{data.source}: {len(data.t)} samples over {duration:.2f} s; '
             f'replay parameters from {params_from}',
             f'{"quantity":<52}{"value":>12} {"unit":<7}{"counts":>10}  lab']
    for row in rows:
        counts = f'{row.counts:>10.1f}' if row.counts is not None and math.isfinite(
            row.counts) else ' ' * 10
        lines.append(f'{row.quantity:<52}{_format(row.value)} {row.unit:<7}{counts}  {row.lab}')
    if not result.has_truth:
        lines.append('no measured truth (tilt/truth or truth_roll_rad): RMS errors are '
                     f'{REFERENCE_LABEL} (the offline smoother with the Kalman parameters; '
                     f'its own RMS sigma {result.reference.rms_std_deg:.3g} deg)')
    for name, a in result.agreements.items():
        verdict = 'match' if a.matches else 'DIFFER'
        late = f', node started {a.late} samples late' if a.late else ''
        lines.append(f'recorded tilt/{name} vs replay: {verdict} ({a.recorded} recorded, '
                     f'{a.replayed} replayed, largest difference {a.max_difference:.3g} rad'
                     f'{late})')
    if any(not a.matches for a in result.agreements.values()):
        lines.append('a recorded estimate differs from its replay when the parameters differ '
                     "(give the nodes' --params-file / -p values) or when a node carried "
                     'state from before the recording (the gyro integral, the Kalman filter): '
                     'start or ~/reset the estimators before recording')
    best = result.best
    if best is not None:
        lines.append(f'best alpha: {best.alpha:g} ({best.score_deg:.3f} deg RMS '
                     f'{_against(result)}, tau {best.time_constant:.3g} s)')
    return '\n'.join(lines)


def report_dict(result: Analysis, rows: list[Row], params_from: str, outputs: dict) -> dict:
    """Return the report as a JSON-ready dict (NaN and inf as null)."""
    data = result.data
    return {
        'source': data.source,
        'samples': len(data.t),
        'duration_s': _finite_or_none(float(data.t[-1] - data.t[0]) if len(data.t) else 0.0),
        'parameters_from': params_from,
        'parameters': {name: {k: _finite_or_none(v) for k, v in dataclasses.asdict(p).items()}
                       for name, p in result.params.items()},
        'measurements': [{'quantity': r.quantity, 'value': _finite_or_none(r.value),
                          'unit': r.unit, 'counts': _finite_or_none(r.counts), 'lab': r.lab}
                         for r in rows],
        'rms_error_deg': {k: _finite_or_none(v) for k, v in result.rms_deg.items()},
        'smoothed_reference': {
            'label': REFERENCE_LABEL,
            'rms_sigma_deg': _finite_or_none(result.reference.rms_std_deg),
            'rms_error_deg': _finite_or_none(result.reference.rms_deg),
            'within_two_sigma': _finite_or_none(result.reference.within_two_sigma),
            'samples_scored': int(result.reference.mask.sum())},
        'rms_error_vs_smoothed_reference_deg': {
            k: _finite_or_none(v) for k, v in result.reference_rms_deg.items()},
        'recorded_rms_error_deg': {k: _finite_or_none(v)
                                   for k, v in result.recorded_rms_deg.items()},
        'recorded_vs_replayed': {
            name: {'recorded': a.recorded, 'replayed': a.replayed,
                   'max_difference_rad': _finite_or_none(a.max_difference),
                   'matches': a.matches, 'late_samples': a.late}
            for name, a in result.agreements.items()},
        'alpha_sweep': [{'alpha': p.alpha, 'rms_error_deg': _finite_or_none(p.rms_deg),
                         'rms_error_vs_smoothed_reference_deg': _finite_or_none(
                             p.reference_rms_deg),
                         'time_constant_s': _finite_or_none(p.time_constant)}
                        for p in result.sweep],
        'best_alpha': result.best.alpha if result.best is not None else None,
        'best_alpha_scored': _against(result),
        'outputs': outputs,
    }


def write_aligned_csv(result: Analysis, path: pathlib.Path) -> None:
    """Write the aligned series: the shared CSV columns, then estimates and the still mask."""
    data = result.data
    columns = {'t_s': data.t}
    columns.update({name: data.gyro[:, k] for k, name in enumerate(GYRO_COLUMNS)})
    columns.update({name: data.accel[:, k] for k, name in enumerate(ACCEL_COLUMNS)})
    columns[TRUTH_COLUMN] = data.truth
    for name, values in result.estimates.items():
        columns[f'{name}_rad'] = values
        if name in data.recorded:
            columns[f'recorded_{name}_rad'] = published_on_samples(data.recorded[name], values)
    columns['smoothed_rad'] = result.reference.smoothed.tilt
    columns['smoothed_std_rad'] = result.reference.smoothed.std
    columns['still'] = result.still.mask.astype(float)
    table = np.column_stack(list(columns.values()))
    np.savetxt(path, table, delimiter=',', header=','.join(columns), comments='', fmt='%.17g')


def write_plots(result: Analysis, folder: pathlib.Path) -> list[pathlib.Path]:
    """Write the estimates, their errors and the alpha sweep as PNGs; return the paths."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot
    data = result.data
    t = data.t - data.t[0]
    smoothed = result.reference.smoothed
    paths = []
    figure, axes = pyplot.subplots(figsize=(11, 5))
    if result.has_truth:
        axes.plot(t, np.degrees(data.truth), 'k', linewidth=2.0, label='truth')
    for name, values in result.estimates.items():
        axes.plot(t, np.degrees(values), linewidth=0.9, label=name)
    axes.plot(t, np.degrees(smoothed.tilt), color='0.3', linestyle='--', linewidth=1.2,
              label='smoothed (offline)')
    for a, b in result.still.segments:
        axes.axvspan(t[a], t[b - 1], color='0.9', zorder=0)
    axes.set(xlabel='time (s)', ylabel='tilt (deg)',
             title='Tilt estimates (grey: still parts)')
    axes.legend(loc='best')
    axes.grid(True, alpha=0.3)
    paths.append(folder / 'estimates.png')
    figure.savefig(paths[-1], dpi=100)
    pyplot.close(figure)
    figure, axes = pyplot.subplots(figsize=(11, 5))
    if result.has_truth:
        reference, scores = data.truth, result.rms_deg
        axes.plot(t, np.degrees(wrapped_error(smoothed.tilt, data.truth)), color='0.3',
                  linestyle='--', linewidth=1.2,
                  label=f'smoothed ({result.reference.rms_deg:.2f} deg RMS)')
        title, against = 'Estimate minus truth', 'RMS'
    else:
        reference, scores = smoothed.tilt, result.reference_rms_deg
        title = 'Estimate minus the smoothed reference (not a measured truth)'
        against = 'RMS against the smoothed reference'
    band = 2.0 * np.degrees(smoothed.std)
    axes.fill_between(t, -band, band, color='0.85', zorder=0,
                      label='smoothed reference +-2 sigma')
    for name, values in result.estimates.items():
        axes.plot(t, np.degrees(wrapped_error(values, reference)), linewidth=0.9,
                  label=f'{name} ({scores[name]:.2f} deg {against})')
    axes.set(xlabel='time (s)', ylabel='error (deg)', title=title)
    axes.legend(loc='best')
    axes.grid(True, alpha=0.3)
    paths.append(folder / 'errors.png')
    figure.savefig(paths[-1], dpi=100)
    pyplot.close(figure)
    if result.sweep:
        figure, axes = pyplot.subplots(figsize=(7, 4.5))
        alphas = [p.alpha for p in result.sweep]
        if result.has_truth:
            axes.plot(alphas, [p.rms_deg for p in result.sweep], 'o-', label='against the truth')
        axes.plot(alphas, [p.reference_rms_deg for p in result.sweep], 's--',
                  label=REFERENCE_LABEL)
        best = result.best
        if best is not None:
            axes.plot([best.alpha], [best.score_deg], 'r*', markersize=14,
                      label=f'best alpha {best.alpha:g}')
        axes.legend(loc='best')
        axes.set(xlabel='alpha', ylabel='RMS error (deg)',
                 title='Complementary filter: alpha sweep (Task 10)')
        axes.grid(True, alpha=0.3)
        paths.append(folder / 'alpha_sweep.png')
        figure.savefig(paths[-1], dpi=100)
        pyplot.close(figure)
    return paths


def parse_alphas(text: str) -> list[float]:
    """Return the alphas of ``--alpha 0.5,0.9,0.98``, each in [0, 1]."""
    try:
        alphas = [float(item) for item in text.split(',') if item.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a comma-separated list of numbers: {text}')
    if not all(0.0 <= a <= 1.0 for a in alphas):
        raise argparse.ArgumentTypeError('every alpha must be in [0, 1]')
    return alphas


def parse_arguments(args: list[str]) -> argparse.Namespace:
    """Return the command line options."""
    parser = argparse.ArgumentParser(
        prog='analyze', description="The lab's measurement table and plots from a rosbag2 "
        '(mcap or sqlite3) or a recording CSV.')
    parser.add_argument('bag', nargs='?', help='rosbag2 folder (or .mcap / .db3 file)')
    parser.add_argument('--csv', metavar='FILE', help='analyse a recording CSV instead')
    parser.add_argument('--params-file', metavar='YAML', action='append', default=[],
                        help='estimator parameters, as given to the nodes with --params-file '
                        '(repeatable; a later file overrides an earlier one)')
    parser.add_argument('-p', '--param', action='append', default=[], metavar='NAME:=VALUE',
                        help='set an estimator parameter for the replay (after the file)')
    parser.add_argument('--alpha', type=parse_alphas, default=list(DEFAULT_ALPHAS),
                        metavar='A,B,...', help='alpha values to sweep (Task 10)')
    parser.add_argument('--out', metavar='DIR', help='folder for the plots and the aligned '
                        'CSV (default: analysis_<input name>)')
    parser.add_argument('--no-plots', action='store_true', help='write no plots')
    parser.add_argument('--json', action='store_true', help='print the report as JSON')
    parser.add_argument('--imu-topic', default=IMU_TOPIC)
    parser.add_argument('--truth-topic', default=TRUTH_TOPIC)
    parser.add_argument('--gyro-full-scale', type=int, default=250, choices=GYRO_FULL_SCALES_DPS,
                        help='gyro full scale in deg/s, for counts (default 250)')
    parser.add_argument('--accel-full-scale', type=int, default=4, choices=ACCEL_FULL_SCALES_G,
                        help='accelerometer full scale in g, for counts (default 4)')
    options = parser.parse_args(args)
    if (options.bag is None) == (options.csv is None):
        parser.error('give a BAG or --csv FILE (one of them)')
    return options


def run(options: argparse.Namespace, out: TextIO = sys.stdout) -> int:
    """Analyse as ``options`` say; print the report; return the exit code."""
    source = pathlib.Path(options.csv or options.bag)
    data = (read_csv(source) if options.csv else
            read_bag(source, options.imu_topic, options.truth_topic))
    params, params_from = estimator_params(options)
    result = analyze(data, params, options.alpha)
    gyro_scale = gyro_counts_per_rad_s(options.gyro_full_scale)
    accel_scale = accel_counts_per_m_s2(options.accel_full_scale)
    rows = measurement_rows(result, gyro_scale, accel_scale)
    named = pathlib.Path(os.path.abspath(source))   # `analyze .`: the folder's name, no link
    folder = pathlib.Path(
        options.out or f'analysis_{named.stem if named.is_file() else named.name}')
    folder.mkdir(parents=True, exist_ok=True)
    write_aligned_csv(result, folder / 'aligned.csv')
    outputs = {'csv': str(folder / 'aligned.csv')}
    if not options.no_plots:
        outputs['plots'] = [str(p) for p in write_plots(result, folder)]
    if options.json:
        print(json.dumps(report_dict(result, rows, params_from, outputs), indent=2), file=out)
    else:
        print(table_text(result, rows, params_from), file=out)
        print('wrote ' + ', '.join([outputs['csv'], *outputs.get('plots', [])]), file=out)
    return 0


def main(args: list[str] | None = None) -> None:
    """Run the command line tool; an unusable input gives one message and exit code 1."""
    options = parse_arguments(sys.argv[1:] if args is None else args)
    try:
        code = run(options)
    except InputError as error:
        print(f'analyze: {error}', file=sys.stderr)
        code = 1
    except OSError as error:  # the input or the output folder cannot be read or written
        print(f'analyze: {error.filename or options.bag or options.csv}: '
              f'{error.strerror or error}', file=sys.stderr)
        code = 1
    sys.exit(code)


if __name__ == '__main__':
    main()
