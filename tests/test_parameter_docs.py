"""docs/parameters.md against the parameter schema, and the schema's own consistency.

As python-control's docstrings_test holds each docstring against its signature: a parameter
added to the schema without its row in the page, or a row left behind, fails here.
"""

from pathlib import Path

import pytest

from cndsc_core import controllers, parameter_docs, schema
from cndsc_core.builders import (
    BUILTIN_CONTROLLERS,
    plant_from_parameters,
    reference_from_parameters,
)
from cndsc_core.checks import ParameterError

PAGE = Path(__file__).resolve().parents[1] / 'docs' / 'parameters.md'
#: Where each node's parameters are documented: its own block, and the shared ones.
NODE_BLOCKS = {'plant': ('plant', 'disturbances'), 'reference': ('reference',),
               'controller': ('controller',), 'feeder': ('feeder',),
               'recorder': ('recorder',)}


def documented():
    return parameter_docs.documented_blocks(PAGE.read_text())


def rows(text):
    """The parameter names of a block's table rows."""
    return {line.split('`')[1] for line in text.splitlines() if line.startswith('| `')}


def test_the_page_holds_every_table_as_the_schema_writes_it():
    page, made = documented(), parameter_docs.blocks()
    assert sorted(page) == sorted(made), 'blocks missing from or unknown to the page'
    stale = [name for name in made if page[name] != made[name]]
    assert not stale, (f'docs/parameters.md differs from the schema in {stale}: run '
                       '`python -m cndsc_core.parameter_docs docs/parameters.md`')


@pytest.mark.parametrize('node', sorted(schema.NODE_TABLES))
def test_every_parameter_a_node_declares_has_a_row(node):
    page = documented()
    listed = set().union(*(rows(page[block]) for block in NODE_BLOCKS[node]))
    shared = {name for name in rows(page['run']) if name in schema.node_table(node)}
    own = set(schema.node_table(node)) - set(schema.RUN_PARAMETERS)
    overridden = {name for name, p in schema.NODE_TABLES[node].items()
                  if name in schema.RUN_PARAMETERS and schema.RUN_PARAMETERS[name] != p}
    assert own | overridden <= listed, f'{node}: undocumented {sorted(own - listed)}'
    assert set(schema.node_table(node)) <= listed | shared
    assert listed <= set(schema.node_table(node)), f'{node}: rows of no parameter'


def test_the_dsc_laws_parameters_have_rows():
    names = {p.name for kind in BUILTIN_CONTROLLERS.values() for p in kind.PARAMETERS}
    assert rows(documented()['dsc']) == names


def test_every_default_passes_its_own_check_and_has_a_description():
    tables = [*schema.NODE_TABLES.values(), schema.EVERY_NODE]
    for parameter in (p for table in tables for p in table.values()):
        assert parameter.description, parameter.name
        assert parameter.check(parameter.default) == parameter.default, parameter.name


def test_a_bad_value_is_refused_by_name():
    with pytest.raises(ParameterError, match=r'^rate: must be >= 1.0 \(got 0.5\)'):
        schema.RUN_PARAMETERS['rate'].check(0.5)
    with pytest.raises(ParameterError, match=r'^mode: must be one of lockstep, realtime'):
        schema.PLANT_NODE['mode'].check('fast')


def test_one_parameter_class():
    assert controllers.Parameter is schema.Parameter
    with pytest.raises(ValueError, match='rate: declared twice'):
        schema.table(schema.RUN_PARAMETERS['rate'], schema.RUN_PARAMETERS['rate'])


def defaults(parameters, **given):
    return {**{name: p.default for name, p in parameters.items()}, **given}


def test_the_plant_builder_checks_example_against_f_and_g_and_x0():
    with pytest.raises(ParameterError, match='^f: example 0 needs the expressions f and g'):
        plant_from_parameters(defaults(schema.PLANT_PARAMETERS, example=0))
    with pytest.raises(ParameterError, match='^f: f and g are given by example 1'):
        plant_from_parameters(defaults(schema.PLANT_PARAMETERS, f=['x1', 'x2', '0']))
    with pytest.raises(ParameterError, match='^x0: needs 3 values'):
        plant_from_parameters(defaults(schema.PLANT_PARAMETERS, x0=[0.0, 0.0]))
    plant, x0 = plant_from_parameters(defaults(schema.PLANT_PARAMETERS, x0=[0.5]))
    assert plant.order == 3 and list(x0) == [0.5, 0.5, 0.5]


def test_the_reference_builder_refuses_another_kinds_parameter():
    values = defaults(schema.REFERENCE_PARAMETERS)
    with pytest.raises(ParameterError, match="^phases: not a parameter of reference kind "
                                             r"'sine' \(it takes amplitude, frequency"):
        reference_from_parameters(values, given={'phases': [0.0, 0.0]})
    assert reference_from_parameters(values, given={'amplitude': 1.0}) is not None
