"""Where the installed presets (ROS parameter YAML files) are, how one is read, and how rcl
merges several (:func:`merge_parameters`)."""

import os
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from cndsc_core.builders import COMPOSITE_ONLY, DEFAULT_CONTROLLER_PARAMETERS
from cndsc_core.dsc import CONTROLLER_KINDS
from cndsc_core.plants import EXAMPLES

__all__ = ['PresetError', 'WILDCARD', 'ParamsFile', 'preset_path', 'example_presets',
           'read_params_file', 'merge_parameters', 'write_normalised_copy', 'write_params_file',
           'example_preset_text', 'write_example_presets']


class PresetError(ValueError):
    """A parameter file that is missing or not ROS parameter YAML."""


def preset_path(package: str, name: str) -> Path:
    """Path of ``share/<package>/config/<name>`` in this Python prefix or an ament prefix."""
    prefixes = [sys.prefix] + [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(':') if p]
    for prefix in prefixes:
        candidate = Path(prefix) / 'share' / package / 'config' / name
        if candidate.is_file():
            return candidate
    raise PresetError(f'preset {package}/config/{name} is not installed under any of '
                      f'{", ".join(prefixes)} (run make setup, or source your workspace)')


def example_presets(example: int, reference: str = 'sine') -> list[Path]:
    """The preset files of a paper example: plant, controllers, reference."""
    return [preset_path('cndsc_plant', f'example{example}.yaml'),
            preset_path('cndsc_controller', f'example{example}.yaml'),
            preset_path('cndsc_reference', f'{reference}.yaml')]


#: The section of a parameter file that applies to every node (rcl's ``/**``).
WILDCARD = '/**'


def _section_name(name: object) -> str:
    """A section's node name as the graph names it: ``/dsc_pe`` → ``dsc_pe``; ``/**`` and
    ``**`` → :data:`WILDCARD`."""
    name = str(name)
    return WILDCARD if name in ('/**', '**') else name.lstrip('/')


@dataclass(frozen=True)
class ParamsFile:
    """One ROS parameter file as rcl reads it, read once (:func:`read_params_file`).

    Attributes
    ----------
    path : Path
    sections : dict
        Node name (or :data:`WILDCARD`) → ``{parameter: value}``, in the file's order.
    """

    path: Path
    sections: Mapping[str, Mapping[str, Any]]

    @property
    def wildcard(self) -> Mapping[str, Any]:
        """The :data:`WILDCARD` section's parameters (empty without one)."""
        return self.sections.get(WILDCARD, {})


def read_params_file(path: str | os.PathLike[str], nodes: Sequence[str] | None = None
                     ) -> ParamsFile:
    """Read ``path`` as ROS parameter YAML (``node: ros__parameters: {...}``), with its
    section names normalised (:func:`_section_name`).

    Sections may be written as rcl reads them: ``dsc_pe:``, ``/dsc_pe:``, and ``/**:`` for
    every node; YAML anchors and aliases are expanded (the file the nodes get is a normalised
    copy, :func:`write_normalised_copy`). With ``nodes`` (the node names of the run), a
    section for any other name is an error: rcl would ignore it silently. Raises PresetError
    naming the file and the problem.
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
    sections = {}
    for given, section in data.items():
        node = _section_name(given)
        if nodes is not None and node != WILDCARD and node not in nodes:
            raise PresetError(f'{path}: section {given!r} is not a node of this graph (nodes: '
                              f'{", ".join(nodes)}; {WILDCARD} for all)')
        if not isinstance(section, dict) or set(section) != {'ros__parameters'} \
                or not isinstance(section['ros__parameters'], dict):
            raise PresetError(f'{path}: section {given!r} must hold exactly one '
                              '"ros__parameters:" mapping')
        if node in sections:
            raise PresetError(f'{path}: sections {given!r} and another name the same node')
        sections[node] = section['ros__parameters']
    return ParamsFile(path, sections)


def merge_parameters(files: Iterable[ParamsFile], nodes: Sequence[str]
                     ) -> dict[str, dict[str, Any]]:
    """What each of ``nodes`` is given by ``files`` in order, ``{node: {name: value}}``: rcl's
    rule, the one merge of the project. In each file the :data:`WILDCARD` section applies to
    every node and the node's own section wins over it; a later file wins per parameter. A
    node no file names gets ``{}``.

    Parameters
    ----------
    files : sequence of ParamsFile
    nodes : sequence of str
    """
    merged: dict[str, dict[str, Any]] = {node: {} for node in nodes}
    for params_file in files:
        for node in nodes:
            merged[node].update({**params_file.wildcard, **params_file.sections.get(node, {})})
    return merged


def write_normalised_copy(params_file: ParamsFile, target: str | os.PathLike[str],
                          nodes: Sequence[str]) -> None:
    """Write ``params_file`` as rcl parses it to ``target``: plain node names, anchors
    expanded, and each :data:`WILDCARD` entry copied into the section of every node in
    ``nodes`` (the run's nodes; a node's own section in the same file wins; sections of other
    nodes are left out). Nodes that do not declare a wildcard name ignore it (their
    ``wildcard_parameters``)."""
    merged = merge_parameters([params_file], nodes)
    write_params_file(target, {node: values for node, values in merged.items() if values})


class _NoAliasDumper(yaml.SafeDumper):
    """rcl's YAML parser does not support aliases: write every list out."""

    def ignore_aliases(self, data: object) -> bool:
        return True


def write_params_file(path: str | os.PathLike[str],
                      sections: Mapping[str, Mapping[str, Any]]) -> None:
    """Write ``{node: {parameter: value}}`` as ROS parameter YAML that rcl can parse."""
    data = {node: {'ros__parameters': parameters} for node, parameters in sections.items()}
    Path(path).write_text(yaml.dump(data, Dumper=_NoAliasDumper, sort_keys=False))


#: The presets of a paper example, written once: the example number is their only input
#: (``{example}``), the law's values are the paper's (``DEFAULT_CONTROLLER_PARAMETERS``).
#: rcl reads no templates, so ``config/example<N>.yaml`` are written from here
#: (:func:`write_example_presets`) and a test holds them to it.
EXAMPLE_PRESET_HEADERS = {
    'cndsc_plant': '# Paper example {example} (Section VI): plant of the table in '
                   'docs/design/equations.md, x(0) = 0.\n',
    'cndsc_controller': '# Paper example {example} (Section VI): k_i = 20, γ_i = 10, '
                        'δ_i = 0.001, α_2 = α_3 = 0.005;\n'
                        '# DSC-PE: β_i = 5, γ_zi = 1. Centers on [-1,1] x [-3,3] x [-5,5]: '
                        '21, 7x7, 7x7x3 nodes.\n'
                        '# The known gains g_i come from the example number (Remark 9).\n',
}


def _example_sections(package: str, example: int) -> dict[str, dict[str, Any]]:
    """``{node: {name: value}}`` of an example's preset of ``package``."""
    n = len(EXAMPLES[example]['g'])
    if package == 'cndsc_plant':
        return {'plant': {'example': example, 'x0': [0.0] * n, 'substeps': 1}}
    lengths = {'alpha': n - 1}  # α_2..α_n; every other one-value list: one per state
    law = {name: value * lengths.get(name, n) if isinstance(value, list) and len(value) == 1
           else value for name, value in DEFAULT_CONTROLLER_PARAMETERS.items()}
    return {kind: {'example': example, **{name: value for name, value in law.items()
                                          if kind == 'dsc_pe' or name not in COMPOSITE_ONLY}}
            for kind in CONTROLLER_KINDS}


def _yaml_value(value: object) -> str:
    return '[' + ', '.join(map(repr, value)) + ']' if isinstance(value, list) else repr(value)


def example_preset_text(package: str, example: int) -> str:
    """The text of ``share/<package>/config/example<example>.yaml`` (plant or controller)."""
    lines = [EXAMPLE_PRESET_HEADERS[package].format(example=example)]
    for node, values in _example_sections(package, example).items():
        lines.append(f'{node}:\n  ros__parameters:\n')
        lines += [f'    {name}: {_yaml_value(value)}\n' for name, value in values.items()]
    return ''.join(lines)


def write_example_presets(src: str | os.PathLike[str]) -> list[Path]:
    """Write every example's plant and controller presets under ``src`` (the packages'
    sources); returns the paths written."""
    written = []
    for package in EXAMPLE_PRESET_HEADERS:
        for example in sorted(EXAMPLES):
            path = Path(src) / package / 'config' / f'example{example}.yaml'
            path.write_text(example_preset_text(package, example))
            written.append(path)
    return written


if __name__ == '__main__':
    for written in write_example_presets(sys.argv[1] if len(sys.argv) > 1 else 'src'):
        print(written)
