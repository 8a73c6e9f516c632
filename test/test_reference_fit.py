"""bench/reference_fit.py splits a tilt error into a reference's scale, lead and offset."""

import math
from pathlib import Path
import sys

BENCH = Path(__file__).resolve().parents[1] / 'bench'
sys.path.insert(0, str(BENCH))

from minseg_tilt.core.recordings import Recording  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import reference_fit  # noqa: E402
from test_bench_accuracy import write_recording  # noqa: E402


def sweep(rate: float = 100.0, seconds: float = 60.0) -> Recording:
    """Return a triangular ±80° sweep at 40 °/s (no sensor readings needed)."""
    t = np.arange(0.0, seconds, 1.0 / rate)
    period = 4 * 80.0 / 40.0
    phase = (t / period) % 1.0
    truth = np.radians(80.0 * (4 * np.abs(phase - 0.5) - 1.0))
    zeros = np.zeros((len(t), 3))
    return Recording(name='sweep', t=t, gyro=zeros, accel=zeros, truth=truth)


def test_a_known_scale_lead_and_offset_are_recovered_and_the_rest_is_the_noise():
    rec = sweep()
    theta = np.degrees(rec.truth)
    rate = np.gradient(theta, rec.t)
    noise = np.random.default_rng(3).normal(0.0, 0.2, len(rec.t))
    error = 0.015 * theta - 0.008 * rate + 0.3 + noise          # deg
    fit = reference_fit.reference_fit(rec, rec.truth + np.radians(error))
    mask = rec.score_mask()
    assert fit.scale == pytest.approx(0.015, abs=5e-4)
    assert fit.lead == pytest.approx(-0.008, abs=1e-3)
    assert fit.offset == pytest.approx(0.3, abs=0.02)
    assert fit.residual == pytest.approx(np.sqrt(np.mean(noise[mask] ** 2)), rel=0.02)
    assert fit.rms == pytest.approx(np.sqrt(np.mean(error[mask] ** 2)), rel=1e-9)


def test_the_error_is_wrapped_before_it_is_fitted():
    rec = sweep()
    fit = reference_fit.reference_fit(rec, rec.truth + 2 * math.pi + math.radians(0.5))
    assert fit.offset == pytest.approx(0.5, abs=1e-9)
    assert fit.residual < 1e-9


def test_an_estimate_that_is_nan_on_the_scored_samples_is_refused_with_the_name():
    rec = sweep()
    with pytest.raises(ValueError, match='sweep: fewer than three scored samples'):
        reference_fit.reference_fit(rec, np.full(len(rec.t), np.nan))


def test_the_table_marks_the_best_rms_and_the_best_residual_of_each_recording():
    a = reference_fit.ReferenceFit(rms=1.0, scale=0.01, lead=-0.005, offset=0.1, residual=0.2)
    b = reference_fit.ReferenceFit(rms=0.8, scale=0.0, lead=0.0, offset=0.0, residual=0.5)
    table = reference_fit.markdown({'rec': {'one': a, 'two': b}})
    assert '| rec | one | 1.000 | +1.00 | -5.0 | +0.100 | **0.200** |' in table
    assert '| rec | two | **0.800** | +0.00 | +0.0 | +0.000 | 0.500 |' in table


def test_a_data_folder_is_fitted_and_the_fixed_step_peers_also_on_uniform_steps(
        tmp_path, capsys, monkeypatch):
    # the peers' packages are bench requirements, not test ones: the accelerometer's own
    # tilt stands in for them
    def tilt(t, gyro, accel):
        return np.arctan2(accel[:, 1], accel[:, 2])
    monkeypatch.setattr(reference_fit, 'PEERS', {'vqf': tilt, 'ahrs_complementary': tilt})
    path = write_recording(tmp_path / 'kind' / 'tilted.csv', n=600)
    lines = path.read_text().splitlines(keepends=True)
    path.write_text(''.join(line for k, line in enumerate(lines) if k % 7 != 3))  # gaps
    assert reference_fit.main(['--data', str(tmp_path)]) == 0
    rows = [line.split('|') for line in capsys.readouterr().out.splitlines()
            if line.startswith('| kind/tilted |')]
    assert [row[2].strip() for row in rows] == [
        'kalman', 'vqf', 'ahrs_complementary', 'vqf@uniform', 'ahrs_complementary@uniform']
    assert all(float(row[3].strip('* ')) < 0.5 for row in rows)


@pytest.mark.parametrize('args, message', [
    (['--only', 'song'], "no recording under {data} has 'song' in its name"),
    (['--data', '{data}/missing'], 'no such folder'),
])
def test_no_recording_to_fit_is_one_line_and_a_nonzero_exit(tmp_path, capsys, args, message):
    write_recording(tmp_path / 'broad' / 'x.csv', n=600)
    args = [a.format(data=tmp_path) for a in args]
    if '--data' not in args:
        args += ['--data', str(tmp_path)]
    assert reference_fit.main(args) == 1
    err = capsys.readouterr().err
    assert message.format(data=tmp_path) in err and err.count('\n') == 1


def test_ctrl_c_during_the_fit_ends_with_one_line_and_exit_130(tmp_path, capsys, monkeypatch):
    def interrupted(rec):
        raise KeyboardInterrupt
    monkeypatch.setattr(reference_fit, 'filters', interrupted)
    write_recording(tmp_path / 'broad' / 'x.csv', n=600)
    assert reference_fit.main(['--data', str(tmp_path)]) == 130
    err = capsys.readouterr().err
    assert err == 'reference_fit: interrupted\n'
