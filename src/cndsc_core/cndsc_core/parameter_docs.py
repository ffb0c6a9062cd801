"""docs/parameters.md's parameter tables, written from the schema (:mod:`cndsc_core.schema`).

Each table sits in the page between ``<!-- schema: NAME -->`` and ``<!-- /schema -->``;
``python -m cndsc_core.parameter_docs docs/parameters.md`` rewrites them, and a test holds
the page against :func:`blocks`. No ROS import.
"""

import re
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from cndsc_core import schema
from cndsc_core.builders import BUILTIN_CONTROLLERS

__all__ = ['BLOCK', 'blocks', 'render', 'rewrite', 'documented_blocks']

#: One generated block of the page: its name and its text.
BLOCK = re.compile(r'<!-- schema: (\w+) -->\n(.*?)<!-- /schema -->', re.S)
#: ROS parameter type of each Python type of a default.
_TYPES = ((bool, 'bool'), (int, 'integer'), (float, 'double'), (str, 'string'))
#: Names of the roles in the tables.
_NODES = {'plant': 'plant', 'reference': 'reference', 'controller': 'controller',
          'feeder': 'feeder', 'recorder': 'recorder'}


def _type(default: Any) -> str:
    listed = isinstance(default, (list, tuple))
    model = default[0] if listed and default else default
    name = next((label for kind, label in _TYPES if isinstance(model, kind)), 'string')
    return f'{name}[]' if listed else name


def _number(value: object) -> str:
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e7:
        return repr(value)
    return f'{value:g}' if isinstance(value, float) else str(value)


def _value(value: object) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_value(v) for v in value) + ']'
    if isinstance(value, str):
        return value if value else "''"
    return _number(value)


def _allowed(parameter: schema.Parameter) -> str:
    rules = []
    if parameter.choices:
        rules.append('one of ' + ', '.join(map(str, parameter.choices)))
    if parameter.low is not None and parameter.high is not None:
        rules.append(f'{_number(parameter.low)} … {_number(parameter.high)}')
    else:
        if parameter.low is not None:
            rules.append(f'≥ {_number(parameter.low)}')
        if parameter.high is not None and parameter.above is None:
            rules.append(f'≤ {_number(parameter.high)}')
    if parameter.above is not None:
        rules.append(f'> {_number(parameter.above)}'
                     + ('' if parameter.high is None else f', ≤ {_number(parameter.high)}'))
    return '; '.join(rules) or '—'


def render(parameters: Iterable[schema.Parameter], nodes: dict | None = None) -> str:
    """A markdown table of ``parameters`` (:class:`~cndsc_core.schema.Parameter`), with a
    column of the nodes that declare each when ``nodes`` (name -> text) is given."""
    head = ['parameter', 'type', 'default', 'allowed', 'description']
    if nodes is not None:
        head.insert(4, 'nodes')
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for p in parameters:
        row = [f'`{p.name}`', _type(p.default), f'`{_value(p.default)}`', _allowed(p),
               p.description]
        if nodes is not None:
            row.insert(4, nodes[p.name])
        lines.append('| ' + ' | '.join(row) + ' |')
    return '\n'.join(lines) + '\n'


def _own(node: str, *apart: dict) -> str:
    """The node's rows: its entries that are not a run-level entry as it stands, nor in the
    tables ``apart``."""
    table = schema.NODE_TABLES[node]
    own = [p for name, p in table.items() if schema.RUN_PARAMETERS.get(name) != p
           and not any(name in other for other in apart)]
    shared = [name for name, p in table.items() if schema.RUN_PARAMETERS.get(name) == p]
    note = (f'\nAlso the run-level {", ".join(f"`{n}`" for n in shared)}; and '
            if shared else '\nAlso ')
    return render(own) + note + 'the parameters every node declares.\n'


def blocks() -> dict:
    """name -> text of every generated block of docs/parameters.md."""
    every = set(schema.EVERY_NODE)
    declared_by = {}
    for name in schema.RUN_PARAMETERS:
        users = [role for role, table in schema.NODE_TABLES.items()
                 if name in table or name in every]
        declared_by[name] = 'every node' if len(users) == len(_NODES) else ', '.join(users)
    return {
        'run': render(schema.RUN_PARAMETERS.values(), declared_by),
        'plant': _own('plant', schema.DISTURBANCE_PARAMETERS),
        'disturbances': render(schema.DISTURBANCE_PARAMETERS.values()),
        'reference': _own('reference'),
        'controller': _own('controller'),
        'dsc': render(BUILTIN_CONTROLLERS['dsc_pe'].PARAMETERS),
        'feeder': _own('feeder'),
        'recorder': _own('recorder'),
    }


def documented_blocks(text: str) -> dict:
    """name -> text of the generated blocks found in a page's ``text``."""
    return {match.group(1): match.group(2) for match in BLOCK.finditer(text)}


def rewrite(text: str) -> str:
    """``text`` with every generated block written anew from the schema."""
    made = blocks()
    return BLOCK.sub(lambda m: f'<!-- schema: {m.group(1)} -->\n{made[m.group(1)]}'
                     '<!-- /schema -->', text)


if __name__ == '__main__':
    for page in sys.argv[1:]:
        path = Path(page)
        path.write_text(rewrite(path.read_text()))
