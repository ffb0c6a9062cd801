"""The container's command line and the composed run's commands, no ROS process."""

import subprocess
import sys
from pathlib import Path

import pytest

from cndsc_runtime.container import ContainerError, load_class, parse_nodes
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.orchestration import COMPOSED, _commands
from cndsc_tools.supervision import ExperimentError

PLANT = 'cndsc_plant.plant_node:PlantNode'


def test_groups_split_at_each_node_flag():
    argv = ['--node', PLANT, '--ros-args', '-p', 'rate:=500.0', '--node',
            'cndsc_runtime.recorder_node:RecorderNode']
    assert parse_nodes(argv) == [(PLANT, ['--ros-args', '-p', 'rate:=500.0']),
                                 ('cndsc_runtime.recorder_node:RecorderNode', [])]


@pytest.mark.parametrize('argv, message', [
    ([], '--node: give at least one node'),
    (['--ros-args', '--node', PLANT], '--ros-args: every node starts with --node'),
    (['--node'], "--node: expected MODULE:CLASS, got 'nothing'"),
    (['--node', '--ros-args'], "--node: expected MODULE:CLASS, got '--ros-args'"),
    (['--node', 'cndsc_plant.plant_node'], 'expected MODULE:CLASS'),
    (['--node', 'a:b:c'], 'expected MODULE:CLASS'),
])
def test_bad_command_lines(argv, message):
    with pytest.raises(ContainerError, match=message):
        parse_nodes(argv)


def test_load_class():
    assert load_class(PLANT).__name__ == 'PlantNode'
    with pytest.raises(ContainerError, match='no_such_module'):
        load_class('no_such_module:Node')
    with pytest.raises(ContainerError, match='no class Nothing in cndsc_plant.plant_node'):
        load_class('cndsc_plant.plant_node:Nothing')


@pytest.mark.parametrize('argv, message', [
    ([], '--node: give at least one node'),
    (['--node', 'cndsc_plant.plant_node:Nothing'], 'no class Nothing'),
])
def test_the_container_refuses_bad_input_with_one_line(argv, message):
    result = subprocess.run([sys.executable, '-m', 'cndsc_runtime.container', *argv],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.startswith('cndsc_container: ') and message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not result.stdout


def groups(command):
    """Each node's group of the container's command line: {class: its arguments}."""
    return {spec.split(':')[1]: args for spec, args in parse_nodes(command[3:])}


def test_one_container_with_each_node_s_own_arguments(tmp_path):
    spec = ExperimentSpec(example=1, controller='dsc_pe', duration=1.0, out=tmp_path / 'run',
                          composed=True, noise_std=(1e-3,))
    [(name, roles, command)] = _commands(spec.resolve(), tmp_path / 'run_params.yaml', [])
    assert name == COMPOSED and command[1:3] == ['-m', 'cndsc_runtime.container']
    assert roles == ('plant', 'reference', 'controller', 'recorder')  # closed in this order
    nodes = groups(command)
    assert list(nodes) == ['PlantNode', 'ReferenceNode', 'ControllerNode', 'RecorderNode']
    for node, args in nodes.items():
        assert args[0] == '--ros-args', node
        assert str(tmp_path / 'run_params.yaml') in args
        sim_time = '-p' in args and 'use_sim_time:=true' in args
        assert sim_time == (node in ('ReferenceNode', 'ControllerNode')), node
    controller = nodes['ControllerNode']
    assert controller[-4:] == ['-r', '__node:=dsc_pe', '-r', '/plant/state:=/plant/measured']
    assert not any(arg.startswith('__node') for arg in nodes['PlantNode'])


def test_an_external_controller_is_not_in_the_container(tmp_path):
    spec = ExperimentSpec(example=1, controller=None, duration=1.0, out=tmp_path / 'run',
                          composed=True, controller_command=f'{sys.executable} -V')
    external, container = _commands(spec.resolve(), Path('run_params.yaml'), [])
    assert external[:2] == ('external_controller', 'controller') and external[3] is True
    assert container[1] == ('plant', 'reference', 'recorder')
    assert list(groups(container[2])) == ['PlantNode', 'ReferenceNode', 'RecorderNode']


@pytest.mark.parametrize('role, command', [('plant', None), ('controller', None),
                                           ('recorder', f'{sys.executable} -V')])
def test_no_launch_prefix_for_a_role_inside_the_container(tmp_path, role, command):
    spec = ExperimentSpec(example=1, controller=None if command else 'dsc_pe', duration=1.0,
                          out=tmp_path / 'run', composed=True, controller_command=command,
                          prefixes=(f'{role}={sys.executable}',))
    with pytest.raises(ExperimentError, match=rf'^--prefix: {role} runs inside the one '
                       'container process of --composed') as raised:
        spec.check()
    assert raised.value.exit_code == 2 and not (tmp_path / 'run').exists()


def test_an_external_controller_keeps_its_launch_prefix(tmp_path):
    spec = ExperimentSpec(example=1, controller=None, duration=1.0, out=tmp_path / 'run',
                          composed=True, controller_command=f'{sys.executable} -V',
                          prefixes=(f'controller={sys.executable} -X dev',))
    external, _container = _commands(spec.resolve(), Path('run_params.yaml'), [])
    assert external[2][:3] == [sys.executable, '-X', 'dev'] and external[4] is True
