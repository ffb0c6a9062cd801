"""Where the installed presets (ROS parameter YAML files) are, and how to check one."""

import os
import sys
from pathlib import Path

import yaml

__all__ = ['PresetError', 'preset_path', 'example_presets', 'check_params_file',
           'write_params_file']


class PresetError(ValueError):
    """A parameter file that is missing or not ROS parameter YAML."""


def preset_path(package, name):
    """Path of ``share/<package>/config/<name>`` in this Python prefix or an ament prefix."""
    prefixes = [sys.prefix] + [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(':') if p]
    for prefix in prefixes:
        candidate = Path(prefix) / 'share' / package / 'config' / name
        if candidate.is_file():
            return candidate
    raise PresetError(f'preset {package}/config/{name} is not installed under any of '
                      f'{", ".join(prefixes)} (run make setup, or source your workspace)')


def example_presets(example, reference='sine'):
    """The preset files of a paper example: plant, controllers, reference."""
    return [preset_path('cndsc_plant', f'example{example}.yaml'),
            preset_path('cndsc_controller', f'example{example}.yaml'),
            preset_path('cndsc_reference', f'{reference}.yaml')]


def check_params_file(path, nodes=None):
    """Check that ``path`` is readable ROS parameter YAML (``node: ros__parameters: {...}``).

    With ``nodes`` (the node names of the run), a section for any other name is an error:
    rcl would ignore it silently. Returns the parsed mapping; raises PresetError naming the
    file and the problem.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise PresetError(f'{path}: cannot read parameter file: {error.strerror}') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark else ''
        raise PresetError(f'{path}: not valid YAML{where}') from None
    if not isinstance(data, dict) or not data:
        raise PresetError(f'{path}: expected "node_name: ros__parameters: {{...}}" mappings')
    for node, section in data.items():
        if nodes is not None and node not in nodes:
            raise PresetError(f'{path}: section {node!r} is not a node of this graph (nodes: '
                              f'{", ".join(nodes)})')
        if not isinstance(section, dict) or set(section) != {'ros__parameters'} \
                or not isinstance(section['ros__parameters'], dict):
            raise PresetError(f'{path}: section {node!r} must hold exactly one '
                              '"ros__parameters:" mapping')
    return data


class _NoAliasDumper(yaml.SafeDumper):
    """rcl's YAML parser does not support aliases: write every list out."""

    def ignore_aliases(self, data):
        return True


def write_params_file(path, sections):
    """Write ``{node: {parameter: value}}`` as ROS parameter YAML that rcl can parse."""
    data = {node: {'ros__parameters': parameters} for node, parameters in sections.items()}
    Path(path).write_text(yaml.dump(data, Dumper=_NoAliasDumper, sort_keys=False))
