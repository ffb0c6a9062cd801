"""The examples' presets are written once: each config/example<N>.yaml is what
:func:`cndsc_tools.presets.example_preset_text` writes for N, and holds the paper's values."""

from pathlib import Path

import pytest
import yaml

from cndsc_core.builders import DEFAULT_CONTROLLER_PARAMETERS
from cndsc_core.plants import EXAMPLES
from cndsc_tools.presets import EXAMPLE_PRESET_HEADERS, example_preset_text

SRC = Path(__file__).resolve().parents[1] / 'src'


@pytest.mark.parametrize('package', sorted(EXAMPLE_PRESET_HEADERS))
@pytest.mark.parametrize('example', sorted(EXAMPLES))
def test_the_preset_file_is_the_one_definition_for_its_example(package, example):
    path = SRC / package / 'config' / f'example{example}.yaml'
    assert path.read_text() == example_preset_text(package, example), (
        f'{path} differs from cndsc_tools.presets: run `python -m cndsc_tools.presets src`')


@pytest.mark.parametrize('example', sorted(EXAMPLES))
def test_the_controller_presets_differ_only_in_the_example_and_hold_the_paper_values(example):
    sections = yaml.safe_load(example_preset_text('cndsc_controller', example))
    assert sorted(sections) == ['dsc_classic', 'dsc_pe']
    for kind, section in sections.items():
        values = section['ros__parameters']
        assert values.pop('example') == example
        for name, value in values.items():
            paper = DEFAULT_CONTROLLER_PARAMETERS[name]
            if isinstance(paper, list) and len(paper) == 1:
                assert set(value) == set(paper), f'{kind}.{name}'
            else:
                assert value == paper, f'{kind}.{name}'
    assert set(sections['dsc_pe']['ros__parameters']) - set(
        sections['dsc_classic']['ros__parameters']) == {'beta', 'gamma_z'}
