"""
``bode``: the amplitude responses of Ha and Hg for an alpha and Ts, as in the lab's Figure 3.6.

Plots |Ha| (accelerometer, low-pass) and |Hg| (gyro, high-pass) of eq. 3.3/3.4 from 1/1000
of the Nyquist frequency to the Nyquist frequency, marks their crossover and prints the
time constant τ = α·Ts/(1−α), with the responses at the frequencies asked for.
"""

import argparse
import json
import math
import os
import sys

from minseg_tilt.core.estimators import time_constant
from minseg_tilt.core.frequency_response import amplitude_responses, crossover_frequency
import numpy as np


def decibels(magnitude: np.ndarray) -> np.ndarray:
    """Return 20·log10(magnitude), -inf for 0."""
    with np.errstate(divide='ignore'):
        return 20.0 * np.log10(magnitude)


def plot(alpha: float, sample_time: float, path: str, points: int = 400) -> None:
    """Write the amplitude figure (log frequency, dB) with the crossover marked."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot
    nyquist = 0.5 / sample_time
    frequencies = np.logspace(math.log10(nyquist) - 3.0, math.log10(nyquist), points)
    ha, hg = amplitude_responses(alpha, sample_time, frequencies)
    figure, axes = pyplot.subplots(figsize=(8, 5))
    axes.semilogx(frequencies, decibels(ha), label='|Ha| accelerometer (low-pass)')
    axes.semilogx(frequencies, decibels(hg), label='|Hg| gyro (high-pass)')
    crossover = crossover_frequency(alpha, sample_time)
    if math.isfinite(crossover):
        axes.axvline(crossover, color='k', linestyle='--',
                     label=f'crossover {crossover:.3g} Hz')
    axes.set(xlabel='frequency (Hz)', ylabel='amplitude (dB)', ylim=(-60.0, 5.0),
             title=f'Complementary filter, alpha = {alpha:g}, Ts = {sample_time:g} s, '
             f'tau = {time_constant(alpha, sample_time):.3g} s')
    axes.grid(True, which='both', alpha=0.3)
    axes.legend(loc='lower left')
    figure.savefig(path, dpi=100)
    pyplot.close(figure)


def parse_frequencies(text: str) -> list[float]:
    """Return the frequencies (Hz) of ``--freq 0.1,1,5``."""
    try:
        values = [float(item) for item in text.split(',') if item.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a comma-separated list of numbers: {text}')
    if not all(v > 0.0 for v in values):
        raise argparse.ArgumentTypeError('frequencies must be positive')
    return values


def parse_arguments(args: list[str]) -> argparse.Namespace:
    """Return the command line options."""
    parser = argparse.ArgumentParser(
        prog='bode', description='Amplitude responses of Ha and Hg (lab eq. 3.3/3.4, '
        'Figure 3.6).')
    parser.add_argument('--alpha', type=float, default=0.98, help='filter constant (0.98)')
    parser.add_argument('--ts', type=float, default=0.04, help='sample time Ts in s (0.04)')
    parser.add_argument('--freq', type=parse_frequencies, default=[],
                        help='also print the responses at these frequencies (Hz)')
    parser.add_argument('--out', '-o', default='bode.png', help='plot file (bode.png); '
                        '"" = no plot')
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')
    options = parser.parse_args(args)
    if not 0.0 <= options.alpha <= 1.0:
        parser.error('--alpha must be in [0, 1]')
    if not 0.0 < options.ts < math.inf:
        parser.error(f'--ts must be a positive number of seconds, got {options.ts}')
    if options.out:
        from matplotlib.backend_bases import FigureCanvasBase
        suffix = os.path.splitext(options.out)[1].lstrip('.').lower()
        if suffix not in FigureCanvasBase.get_supported_filetypes():
            parser.error(f'--out {options.out}: not an image file name (.png, .svg, .pdf, ...)')
        folder = os.path.dirname(os.path.abspath(options.out))
        if not os.path.isdir(folder):
            parser.error(f'--out {options.out}: no folder {folder}')
    if any(f > 0.5 / options.ts for f in options.freq):
        parser.error(f'--freq above the Nyquist frequency {0.5 / options.ts:g} Hz')
    return options


def main(args: list[str] | None = None) -> None:
    """Print τ, the crossover and the responses asked for; write the plot."""
    options = parse_arguments(sys.argv[1:] if args is None else args)
    alpha, ts = options.alpha, options.ts
    tau = time_constant(alpha, ts)
    crossover = crossover_frequency(alpha, ts)
    ha, hg = amplitude_responses(alpha, ts, np.array(options.freq))
    if options.out:
        plot(alpha, ts, options.out)
    if options.json:
        def finite(x):
            return x if math.isfinite(x) else None
        print(json.dumps({
            'alpha': alpha, 'sample_time_s': ts, 'time_constant_s': finite(tau),
            'crossover_hz': finite(crossover), 'nyquist_hz': 0.5 / ts,
            'responses': [{'frequency_hz': f, 'ha': float(a), 'hg': float(g)}
                          for f, a, g in zip(options.freq, ha, hg)],
            'plot': options.out or None}, indent=2))
        return
    print(f'alpha = {alpha:g}, Ts = {ts:g} s: time constant tau = alpha*Ts/(1-alpha) = '
          f'{tau:.4g} s')
    print(f'crossover |Ha| = |Hg| at {crossover:.4g} Hz' if math.isfinite(crossover)
          else 'no crossover below the Nyquist frequency: |Ha| > |Hg| everywhere')
    if options.freq:
        print(f'{"f (Hz)":>10}{"|Ha|":>12}{"|Hg|":>12}{"Ha (dB)":>10}{"Hg (dB)":>10}')
        for f, a, g in zip(options.freq, ha, hg):
            print(f'{f:>10.4g}{a:>12.6f}{g:>12.6f}{decibels(a):>10.2f}{decibels(g):>10.2f}')
    if options.out:
        print(f'wrote {options.out}')


if __name__ == '__main__':
    main()
