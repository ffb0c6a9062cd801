"""The repository's layering: what each package may import, and a tree that stands alone."""

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Packages that must import, every module of them, with rclpy and all ROS messages absent.
ROS_FREE = ('cndsc_core', 'cndsc_analysis', 'cndsc_tools')
#: Packages whose modules run inside nodes: they must import with matplotlib and scipy absent
#: (scipy.integrate alone would cost every node process about a second at start-up).
NODE_SIDE = ('cndsc_core', 'cndsc_runtime', 'cndsc_plant', 'cndsc_reference',
             'cndsc_controller')
#: The ROS-free modules of the rclpy packages: node logic and the start-up gate.
ROS_FREE_MODULES = ('cndsc_controller.pairing', 'cndsc_plant.stepping', 'cndsc_plant.timing',
                    'cndsc_reference.schedule', 'cndsc_runtime.driver',
                    'cndsc_runtime.live_view', 'cndsc_runtime.player')
ROS_MODULES = ('rclpy', 'rcl_interfaces', 'sensor_msgs', 'std_msgs', 'rosgraph_msgs',
               'builtin_interfaces')


def import_all_without(packages, blocked):
    """Import every module of ``packages`` in a fresh interpreter in which importing any of
    ``blocked`` fails; returns the CompletedProcess (its stdout lists what was imported)."""
    source = textwrap.dedent(f'''
        import importlib, pkgutil, sys

        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split('.')[0] in {blocked!r}:
                    raise ImportError(f'{{name}} is blocked in this test')

        sys.meta_path.insert(0, Block())
        for package in {packages!r}:
            root = importlib.import_module(package)
            if not hasattr(root, '__path__'):  # a module, not a package
                print(package)
                continue
            for info in pkgutil.walk_packages(root.__path__, package + '.'):
                importlib.import_module(info.name)
                print(info.name)
    ''')
    return subprocess.run([sys.executable, '-c', source], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)


def test_bag_analysis_and_tools_import_without_rclpy():
    result = import_all_without(ROS_FREE, ROS_MODULES)
    assert result.returncode == 0, result.stderr
    imported = result.stdout.split()
    for module in ('cndsc_analysis.bag', 'cndsc_analysis.recovery', 'cndsc_tools.supervision',
                   'cndsc_tools.orchestration', 'cndsc_core.dsc'):
        assert module in imported


def test_node_logic_imports_without_rclpy():
    result = import_all_without(ROS_FREE_MODULES, ROS_MODULES)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == list(ROS_FREE_MODULES)


def test_nothing_on_the_node_side_needs_matplotlib_or_scipy():
    result = import_all_without(NODE_SIDE, ('matplotlib', 'scipy'))
    assert result.returncode == 0, result.stderr
    assert 'cndsc_runtime.recorder_node' in result.stdout.split()


def test_the_blocker_blocks():
    """The two tests above would pass vacuously if blocking did not work."""
    result = import_all_without(('cndsc_runtime',), ('rclpy',))
    assert result.returncode != 0 and 'rclpy is blocked' in result.stderr


@pytest.mark.parametrize('folder', ['src', 'scripts', 'tests', 'docs'])
def test_nothing_points_outside_the_repository(folder):
    needle = 'shared' + '/'  # split so that this file does not match itself
    hits = [f'{path.relative_to(ROOT)}:{number}'
            for path in sorted((ROOT / folder).rglob('*'))
            if path.is_file() and path.suffix in ('.py', '.md', '.yaml', '.xml', '.cfg')
            for number, line in enumerate(path.read_text().splitlines(), 1)
            if needle in line]
    assert not hits, f'references to files outside the repository: {", ".join(hits)}'


def test_no_build_copies_in_the_tree():
    copies = [str(p.relative_to(ROOT)) for p in (ROOT / 'src').glob('*/build')]
    copies += [str(p.relative_to(ROOT)) for p in (ROOT / 'src').glob('*/*.egg-info')]
    assert not copies, f'stale build output in the tree: {", ".join(copies)}'


def test_a_fast_test_cannot_start_a_node():
    """conftest refuses node processes outside the graph tier (this test is not marked)."""
    with pytest.raises(AssertionError, match='mark it pytest.mark.graph'):
        subprocess.Popen([sys.executable, '-m', 'cndsc_plant.plant_node'])
    finished = subprocess.run([sys.executable, '-c', 'print(1)'], capture_output=True,
                              text=True, timeout=30)
    assert finished.stdout == '1\n'
