"""ament's flake8 and pep257 checks, as a ROS 2 package's standard tests run them."""

import pathlib

from ament_flake8.main import main_with_errors as flake8_main
from ament_pep257.main import main as pep257_main
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PATHS = [str(ROOT / p) for p in ('minseg_tilt', 'test', 'launch', 'bench', 'setup.py')
         if (ROOT / p).exists()]


@pytest.mark.linter
def test_flake8_finds_nothing():
    count, errors = flake8_main(argv=PATHS)
    assert count == 0, f'{count} flake8 errors:\n' + '\n'.join(errors)


@pytest.mark.linter
def test_pep257_finds_nothing():
    assert pep257_main(argv=PATHS) == 0
