"""One campaign point on the node graph, in a process of its own.

``python -m cndsc_tools.campaigns.point FIELDS_JSON`` runs
:func:`~cndsc_tools.orchestration.run_experiment` on the ExperimentSpec of those fields. A
Dask task runs in a worker thread, where a run cannot take over SIGINT / SIGTERM, so each
graph run gets a main thread of its own here. Exit code and last stderr line are the run's.
"""

import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.orchestration import run_experiment
from cndsc_tools.supervision import ExperimentError

__all__ = ['spec_fields', 'main']


def spec_fields(spec: ExperimentSpec) -> dict[str, Any]:
    """``spec`` as JSON-ready fields (the inverse of what :func:`main` builds)."""
    fields = dataclasses.asdict(spec)
    fields['out'] = str(spec.out)
    fields['params'] = [str(p) for p in spec.params]
    return {k: list(v) if isinstance(v, tuple) else v for k, v in fields.items()}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the spec of ``argv[0]`` (JSON fields); return the exit code."""
    fields = json.loads((sys.argv[1:] if argv is None else argv)[0])
    fields['out'] = Path(fields['out'])
    fields['params'] = [Path(p) for p in fields['params']]
    defaults = {f.name: f.default for f in dataclasses.fields(ExperimentSpec)}
    for name, value in fields.items():
        if isinstance(defaults.get(name), tuple):
            fields[name] = tuple(value)
    try:
        with open('/dev/null', 'w') as quiet:
            run_experiment(ExperimentSpec(**fields), progress=quiet)
    except ExperimentError as error:
        print(str(error).replace('\n', ' '), file=sys.stderr)
        return error.exit_code
    return 0


if __name__ == '__main__':
    sys.exit(main())
