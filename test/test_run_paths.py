"""``./run`` from another directory: paths and default outputs are the caller's."""

import os
import pathlib
import subprocess

from test_bag_recovery import write_session

ROOT = pathlib.Path(__file__).resolve().parents[1]


def run(cwd: pathlib.Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(ROOT / 'run'), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600.0, env={**os.environ, 'PYTHONPATH': ''})


def test_run_reads_and_writes_relative_to_where_it_is_typed(tmp_path):
    work = tmp_path / 'elsewhere'
    (work / 'bags').mkdir(parents=True)
    write_session(work / 'bags' / 'x', 'mcap', 300)
    result = run(work, 'analyze', 'bags/x', '--no-plots')
    assert result.returncode == 0, result.stderr
    assert (work / 'analysis_x' / 'aligned.csv').is_file()  # the default --out, here
    assert not (ROOT / 'analysis_x').exists()
    assert 'wrote analysis_x/aligned.csv' in result.stdout
    result = run(work, 'record', '-o', 'bags/rec', '--duration', '0.5', '--quiet',
                 'tilt/nobody')
    assert result.returncode == 0, result.stderr
    assert (work / 'bags' / 'rec' / 'metadata.yaml').is_file()
    assert not (ROOT / 'bags').exists()
    (work / 'bags' / 'x' / 'metadata.yaml').unlink()
    result = run(work, 'reindex', 'bags/x')
    assert result.returncode == 0, result.stderr
    assert (work / 'bags' / 'x' / 'metadata.yaml').is_file()
    result = run(work, 'analyze', 'missing/bag')
    assert result.returncode == 1
    assert result.stderr.strip() == 'analyze: missing/bag: no such file or folder'
