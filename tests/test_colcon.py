"""The packages are proper ament packages: colcon builds the ros_ws/ workspace."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.build

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ['cndsc_analysis', 'cndsc_bench', 'cndsc_controller', 'cndsc_core', 'cndsc_interfaces',
            'cndsc_plant', 'cndsc_reference', 'cndsc_runtime', 'cndsc_tools']
ENTRY_POINTS = {'cndsc_plant': ['plant_node'], 'cndsc_reference': ['reference_node'],
                'cndsc_controller': ['controller_node'],
                'cndsc_runtime': ['recorder_node', 'feeder_node', 'replay']}


@pytest.fixture(scope='module')
def colcon():
    found = shutil.which('colcon', path=str(Path(sys.executable).parent))
    assert found, 'colcon-common-extensions is in requirements.txt: run make setup'
    return found


@pytest.fixture(scope='module')
def underlay():
    # The venv is the underlay, as /opt/ros/jazzy is for a full install: ament_cmake and the
    # rosidl generators come from the wheels of src/cndsc_interfaces/requirements-build.txt.
    prefix = Path(sys.prefix)
    assert (prefix / 'share' / 'rosidl_default_generators').is_dir(), 'run make interfaces'
    return {**os.environ, 'AMENT_PREFIX_PATH': str(prefix), 'CMAKE_PREFIX_PATH': str(prefix)}


def test_colcon_lists_every_package(colcon):
    result = subprocess.run([colcon, 'list', '--names-only'], cwd=ROOT / 'ros_ws',
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert sorted(result.stdout.split()) == PACKAGES


@pytest.mark.parametrize('symlink', [False, True], ids=['install', 'symlink-install'])
def test_colcon_build_in_ros_ws(colcon, underlay, tmp_path, symlink):
    # Build, install and log trees go to tmp_path so the source tree stays clean.
    command = [colcon, '--log-base', str(tmp_path / 'log'), 'build',
               '--build-base', str(tmp_path / 'build'),
               '--install-base', str(tmp_path / 'install')]
    if symlink:
        command.append('--symlink-install')
    result = subprocess.run(command, cwd=ROOT / 'ros_ws', env=underlay, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert f'Summary: {len(PACKAGES)} packages finished' in result.stdout
    install = tmp_path / 'install'
    for package, scripts in ENTRY_POINTS.items():
        for script in scripts:
            assert (install / package / 'lib' / package / script).is_file()
        assert (install / package / 'share' / package / 'package.xml').is_file()
        marker = install / package / 'share' / 'ament_index' / 'resource_index' / 'packages'
        assert (marker / package).is_file()
    for package in ('cndsc_plant', 'cndsc_controller'):
        config = install / package / 'share' / package / 'config'
        assert sorted(p.name for p in config.glob('*.yaml')) == [
            'example1.yaml', 'example2.yaml', 'example3.yaml']
    interfaces = install / 'cndsc_interfaces'
    assert (interfaces / 'share' / 'cndsc_interfaces' / 'srv' / 'SwitchController.srv').is_file()
    module = interfaces / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}'
    assert (module / 'site-packages' / 'cndsc_interfaces' / 'srv' / '__init__.py').is_file()
    assert (install / 'setup.bash').is_file()
