"""What a run directory records of what ran: the command, the project's version, package
versions, the given parameter files and every node's effective parameters. No rclpy here.
"""

import datetime
import os
import subprocess
import sys
from collections.abc import Collection, Iterable, Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from cndsc_core.protocol import Parameters
from cndsc_tools.presets import write_params_file

__all__ = ['PACKAGES', 'project_version', 'package_versions', 'effective_sections',
           'provenance', 'plant_label']

#: Distributions whose versions every run records.
PACKAGES = ('ros-jazzy-rclpy', 'ros-rmw-fastrtps-cpp', 'ros-fastrtps', 'numpy', 'scipy',
            'rosbags', 'mcap', 'cndsc_core')


def project_version(start: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """``{'git_commit', 'git_dirty'}`` of the checkout holding ``start`` (default: the
    running script's directory), or ``{'git_commit': None}`` outside one."""
    where = Path(start or Path(sys.argv[0]).resolve().parent)
    try:
        commit = subprocess.run(['git', '-C', str(where), 'rev-parse', 'HEAD'],
                                capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(['git', '-C', str(where), 'status', '--porcelain',
                                '--untracked-files=no'], capture_output=True, text=True,
                               timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return {'git_commit': None}
    if commit.returncode:
        return {'git_commit': None}
    return {'git_commit': commit.stdout.strip(), 'git_dirty': bool(dirty.stdout.strip())}


def package_versions() -> dict[str, str | None]:
    """Installed version of each of :data:`PACKAGES` (None where not installed)."""
    found: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = None
    return found


def effective_sections(node_parameters: Mapping[str, Parameters],
                       run_set: Mapping[str, Collection[str]]) -> dict[str, dict[str, Any]]:
    """``{node: {name: value}}`` of what each node declared, without the names the run sets
    (``run_set``: node → names): a parameter file that, given back with ``--params`` and the
    same options, reproduces the run."""
    return {node: {name: value for name, value in event.values.items()
                   if name not in run_set.get(node, ())}
            for node, event in sorted(node_parameters.items())}


def plant_label(plant: Mapping[str, Any]) -> str:
    """'example N', or 'custom' for a plant of its own f and g (plant parameters)."""
    return f'example {plant["example"]}' if plant.get('example') else 'custom'


def provenance(out: Path, argv: str | None, params: Iterable[Path],
               node_parameters: Mapping[str, Parameters],
               run_set: Mapping[str, Collection[str]]) -> dict[str, Any]:
    """Write ``out/effective_params.yaml`` and return the provenance dict for summary.json
    (the copies of the ``--params`` files are in ``out/params/``).

    Parameters
    ----------
    out : Path
        The run directory.
    argv : str or None
        The command line as run (None: called from Python, not a script).
    params : list of Path
        The ``--params`` files.
    node_parameters : dict
        Node name → its :class:`cndsc_core.protocol.Parameters` event (values, rmw).
    run_set : dict
        Node → names the run sets (left out of effective_params.yaml).
    """
    write_params_file(out / 'effective_params.yaml',
                      effective_sections(node_parameters, run_set))
    rmw = sorted({event.rmw for event in node_parameters.values()})
    return {
        'command': argv,
        'cwd': os.getcwd(),
        'created': datetime.datetime.now().astimezone().isoformat(timespec='seconds'),
        'project': project_version(),
        'packages': package_versions(),
        'rmw_implementation': rmw[0] if len(rmw) == 1 else rmw,
        'python': sys.version.split()[0],
        'params_files': [str(p) for p in params],
        'params_copies': sorted(p.name for p in (out / 'params').glob('*.yaml')),
    }
