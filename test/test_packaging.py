"""colcon build installs what ros2 run and ros2 launch look for; the launch file is sound."""

import ast
import os
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def console_scripts() -> dict[str, str]:
    text = (ROOT / 'setup.py').read_text()
    return dict(re.findall(r"'(\w+) = (minseg_tilt\.\w+):main'", text))


@pytest.fixture(scope='module')
def install(tmp_path_factory) -> pathlib.Path:
    work = tmp_path_factory.mktemp('colcon')
    colcon = pathlib.Path(sys.executable).with_name('colcon')
    run = subprocess.run(
        [str(colcon), 'build', '--base-paths', str(ROOT), '--build-base', str(work / 'build'),
         '--install-base', str(work / 'install')],
        cwd=work, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    return work / 'install' / 'minseg_tilt'


def test_every_executable_is_a_module_of_the_same_name():
    scripts = console_scripts()
    assert {'driver', 'gyro_estimator', 'accel_estimator', 'complementary_estimator',
            'sim', 'demo'} <= set(scripts)
    for name, module in scripts.items():
        assert module == f'minseg_tilt.{name}'
        assert (ROOT / 'minseg_tilt' / f'{name}.py').is_file()


def test_colcon_build_installs_executables_index_config_and_launch(install):
    for name in console_scripts():
        assert os.access(install / 'lib' / 'minseg_tilt' / name, os.X_OK), name
    assert (install / 'share' / 'ament_index' / 'resource_index' / 'packages'
            / 'minseg_tilt').is_file()
    assert (install / 'share' / 'minseg_tilt' / 'package.xml').is_file()
    assert (install / 'share' / 'minseg_tilt' / 'config' / 'minseg_tilt.yaml').is_file()
    assert (install / 'share' / 'minseg_tilt' / 'launch' / 'minseg_tilt.launch.py').is_file()
    site = next((install / 'lib').glob('python3*/site-packages'))
    assert (site / 'minseg_tilt' / 'core' / 'estimators.py').is_file()


def test_installed_executable_runs_and_refuses_a_bad_params_file(install, tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    alpha: 2.0\n')
    site = next((install / 'lib').glob('python3*/site-packages'))
    env = {**os.environ, 'PYTHONPATH': str(site)}
    run = subprocess.run(
        [sys.executable, str(install / 'lib' / 'minseg_tilt' / 'complementary_estimator'),
         '--ros-args', '--params-file', str(bad)],
        capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path)
    assert run.returncode == 2, run.stderr
    assert 'alpha' in run.stderr
    imported = subprocess.run(
        [sys.executable, '-c', 'import minseg_tilt; print(minseg_tilt.__file__)'],
        capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path)
    assert imported.stdout.startswith(str(site)), imported.stdout   # the installed copy


def test_the_installed_demo_loads_the_installed_config(install, tmp_path):
    site = next((install / 'lib').glob('python3*/site-packages'))
    env = {**os.environ, 'PYTHONPATH': str(site), 'AMENT_PREFIX_PATH': str(install)}
    found = subprocess.run(
        [sys.executable, '-c', 'from minseg_tilt.demo import shipped_config; '
         'print(shipped_config())'], capture_output=True, text=True, timeout=60, env=env,
        cwd=tmp_path)
    assert found.returncode == 0, found.stderr
    assert found.stdout.strip() == str(install / 'share' / 'minseg_tilt' / 'config'
                                       / 'minseg_tilt.yaml')


def test_launch_file_names_installed_executables_and_the_installed_config():
    source = (ROOT / 'launch' / 'minseg_tilt.launch.py').read_text()
    tree = ast.parse(source)
    executables = next(
        ast.literal_eval(node.value) for node in ast.walk(tree)
        if isinstance(node, ast.Assign) and getattr(node.targets[0], 'id', '') == 'EXECUTABLES')
    assert set(executables) == {'driver', 'gyro_estimator', 'accel_estimator',
                                'complementary_estimator'}
    assert set(executables) <= set(console_scripts())
    assert "'config'" in source and "'minseg_tilt.yaml'" in source
    assert "DeclareLaunchArgument('port'" in source
    assert "DeclareLaunchArgument('nominal_rate'" in source
    assert any(isinstance(n, ast.FunctionDef) and n.name == 'generate_launch_description'
               for n in tree.body)
