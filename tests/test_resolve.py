"""A run resolved once (cndsc_tools.experiment) and the one rcl merge of parameter files
(cndsc_tools.presets.merge_parameters). No processes."""

import dataclasses

import pytest

import cndsc_tools.experiment as experiment
from cndsc_tools.experiment import ExperimentSpec, ResolvedRun, resolved
from cndsc_tools.inprocess import run_inprocess
from cndsc_tools.presets import ParamsFile, merge_parameters, read_params_file


def write(path, text):
    path.write_text(text)
    return path


def test_merge_wildcard_then_own_section_then_later_files():
    first = ParamsFile('a.yaml', {'/**': {'k': 1, 'w': 'all'}, 'plant': {'k': 2}})
    second = ParamsFile('b.yaml', {'/**': {'k': 3}, 'reference': {'w': 'ref'}})
    merged = merge_parameters([first, second], ['plant', 'reference', 'dsc_pe'])
    # In a.yaml the plant's own k wins over /**; b.yaml's /** k wins over a.yaml's.
    assert merged == {'plant': {'k': 3, 'w': 'all'}, 'reference': {'k': 3, 'w': 'ref'},
                      'dsc_pe': {'k': 3, 'w': 'all'}}
    assert merge_parameters([], ['plant']) == {'plant': {}}


def test_each_params_file_is_read_once_per_run(tmp_path, monkeypatch):
    a = write(tmp_path / 'a.yaml', '/**:\n  ros__parameters:\n    sigma_scale: 2.0\n')
    b = write(tmp_path / 'b.yaml', 'plant:\n  ros__parameters:\n    x0: [0.1]\n')
    reads = []

    def counting(path, nodes=None):
        reads.append(str(path))
        return read_params_file(path, nodes)
    monkeypatch.setattr(experiment, 'read_params_file', counting)
    result = run_inprocess(ExperimentSpec(example=1, controller='dsc_pe', duration=0.05,
                                          out=tmp_path / 'run', params=[a, b]))
    assert result.parameters['plant']['x0'] == [0.1]
    assert result.parameters['dsc_pe']['sigma_scale'] == 2.0
    assert sorted(reads.count(str(p)) for p in (a, b)) == [1, 1]
    assert len(reads) == 5  # the example's three presets, then a and b


def test_the_resolved_run_is_frozen_and_carries_what_is_derived(tmp_path):
    params = write(tmp_path / 'p.yaml', '/**:\n  ros__parameters:\n    start_timeout: 9.0\n'
                   'plant:\n  ros__parameters:\n    example: 0\n    f: [x1, x2, "0", "0"]\n'
                   '    g: ["1", "1", "1", "1"]\n    x0: [0.0, 0.0, 0.0, 0.0]\n')
    spec = ExperimentSpec(example=1, controller='dsc_classic', duration=0.5, rate=200.0,
                          out=tmp_path / 'run', params=[params], mode='realtime')
    run = spec.resolve()
    assert isinstance(run, ResolvedRun) and resolved(run) is run
    assert (run.plant_order, run.steps, run.clock_period) == (4, 100, 10)
    assert run.controller_name == 'dsc_classic' and run.controller.name == 'dsc_classic'
    assert run.nodes == ('plant', 'reference', 'recorder', 'dsc_classic')
    assert run.wildcards == ('start_timeout',)
    assert run.sections(tmp_path / 'bag', 0)['dsc_classic']['order'] == 4
    assert run.origins('plant', 'f') == [f'{params}, section plant']
    with pytest.raises(dataclasses.FrozenInstanceError):
        run.plant_order = 3
