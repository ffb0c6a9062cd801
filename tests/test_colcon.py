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


def build(colcon, env, base, *options):
    """``colcon build`` in ros_ws/ with build, install and log trees under ``base`` (the
    source tree stays clean); the finished process, its success asserted."""
    command = [colcon, '--log-base', str(base / 'log'), 'build', '--build-base',
               str(base / 'build'), '--install-base', str(base / 'install'), *options]
    result = subprocess.run(command, cwd=ROOT / 'ros_ws', env=env, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return result


@pytest.fixture(scope='module')
def workspace(colcon, underlay, tmp_path_factory):
    """The whole workspace built as a user builds it: (install tree, colcon's output)."""
    base = tmp_path_factory.mktemp('workspace')
    return base / 'install', build(colcon, underlay, base).stdout


def check_python_packages(install):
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
    assert (install / 'setup.bash').is_file()


def test_colcon_build_in_ros_ws(workspace):
    install, output = workspace
    assert f'Summary: {len(PACKAGES)} packages finished' in output
    assert sorted(p.name for p in install.iterdir() if p.is_dir()) == PACKAGES
    check_python_packages(install)
    interfaces = install / 'cndsc_interfaces'
    assert (interfaces / 'share' / 'cndsc_interfaces' / 'srv' / 'SwitchController.srv').is_file()
    module = interfaces / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}'
    assert (module / 'site-packages' / 'cndsc_interfaces' / 'srv' / '__init__.py').is_file()


def test_colcon_symlink_install_over_an_underlay(colcon, underlay, workspace, tmp_path):
    """The Python packages in develop mode (--symlink-install), in an overlay on the built
    workspace, which gives them the service types (the CMake package is built once)."""
    env = {**underlay, 'COLCON_PREFIX_PATH': str(workspace[0])}
    result = build(colcon, env, tmp_path, '--symlink-install', '--packages-skip',
                   'cndsc_interfaces')
    python_packages = [p for p in PACKAGES if p != 'cndsc_interfaces']
    assert f'Summary: {len(python_packages)} packages finished' in result.stdout
    install = tmp_path / 'install'
    assert sorted(p.name for p in install.iterdir() if p.is_dir()) == python_packages
    check_python_packages(install)
    # develop mode: the installed package is a link to the source tree
    links = list((install / 'cndsc_core').rglob('*.egg-link')) + [
        p for p in (install / 'cndsc_core').rglob('*') if p.is_symlink()]
    assert links, 'no link back to src/ in the symlink install'
