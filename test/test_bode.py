"""``bode``: Ha and Hg of eq. 3.3/3.4 against their analytic amplitudes, crossover and τ."""

import cmath
import json
import math

from matplotlib import image
from minseg_tilt.bode import main
from minseg_tilt.core.frequency_response import amplitude_responses, crossover_frequency
import numpy as np
import pytest


def analytic(alpha: float, ts: float, f: float) -> tuple[float, float]:
    """Return |Ha| and |Hg| evaluated at z = exp(j·2π·f·Ts) by hand."""
    z = cmath.exp(2j * math.pi * f * ts)
    return abs((1 - alpha) * z / (z - alpha)), abs(alpha * (z - 1) / (z - alpha))


@pytest.mark.parametrize('alpha,ts', [(0.98, 0.04), (0.9, 0.04), (0.5, 0.01), (0.99, 0.005)])
def test_the_responses_match_the_analytic_amplitudes(alpha, ts):
    frequencies = np.array([0.01, 0.1, 1.0, 5.0, 0.5 / ts])
    ha, hg = amplitude_responses(alpha, ts, frequencies)
    expected = np.array([analytic(alpha, ts, f) for f in frequencies])
    np.testing.assert_allclose(ha, expected[:, 0], rtol=1e-12)
    np.testing.assert_allclose(hg, expected[:, 1], rtol=1e-12)


@pytest.mark.parametrize('alpha,ts', [(0.98, 0.04), (0.9, 0.04), (0.5, 0.01)])
def test_the_crossover_is_where_the_amplitudes_meet(alpha, ts):
    f = crossover_frequency(alpha, ts)
    ha, hg = analytic(alpha, ts, f)
    assert ha == pytest.approx(hg, rel=1e-12)
    # for a slow filter it is close to the continuous 1/(2π·τ)
    if alpha >= 0.9:
        tau = alpha * ts / (1 - alpha)
        assert f == pytest.approx(1 / (2 * math.pi * tau), rel=0.1)


def test_a_fast_filter_has_no_crossover():
    assert math.isnan(crossover_frequency(0.2, 0.04))


def test_the_command_prints_tau_the_crossover_and_the_responses(tmp_path, capsys):
    plot = tmp_path / 'bode.png'
    main(['--alpha', '0.9', '--ts', '0.04', '--freq', '0.1,1,12.5', '--json', '-o', str(plot)])
    report = json.loads(capsys.readouterr().out)
    assert report['time_constant_s'] == pytest.approx(0.36)
    assert report['crossover_hz'] == pytest.approx(crossover_frequency(0.9, 0.04))
    for row in report['responses']:
        ha, hg = analytic(0.9, 0.04, row['frequency_hz'])
        assert row['ha'] == pytest.approx(ha, rel=1e-12)
        assert row['hg'] == pytest.approx(hg, rel=1e-12)
    pixels = image.imread(plot)
    assert pixels.shape[:2] == (500, 800) and pixels[..., :3].std() > 0.05


def test_the_text_output_names_tau_and_the_crossover(tmp_path, capsys):
    main(['--alpha', '0.98', '--ts', '0.04', '-o', ''])
    text = capsys.readouterr().out
    assert 'tau = alpha*Ts/(1-alpha) = 1.96 s' in text
    assert 'crossover |Ha| = |Hg| at 0.0812 Hz' in text


def test_a_frequency_above_nyquist_is_refused(capsys):
    with pytest.raises(SystemExit):
        main(['--ts', '0.04', '--freq', '20', '-o', ''])
    assert 'Nyquist' in capsys.readouterr().err


@pytest.mark.parametrize('options, message', [
    (['--ts', 'inf'], '--ts must be a positive number of seconds, got inf'),
    (['-o', 'no_such_folder/b.png'], '--out no_such_folder/b.png: no folder'),
    (['-o', 'b.xyz'], '--out b.xyz: not an image file name'),
])
def test_options_it_cannot_honour_are_refused_in_one_line(tmp_path, monkeypatch, capsys,
                                                          options, message):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as ended:
        main(options)
    assert ended.value.code == 2
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
