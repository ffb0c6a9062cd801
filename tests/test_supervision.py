"""cndsc_tools.supervision on plain child processes (no DDS): every way out stops them."""

import sys

import pytest

from cndsc_tools.supervision import ExperimentError, run_graph

SLEEPER = [sys.executable, '-c', 'import time; print("up", flush=True); time.sleep(60)']


def _run_graph(tmp_path, run):
    commands = [('recorder', 'recorder', SLEEPER), ('plant', 'plant', SLEEPER)]
    return run_graph(commands, {}, tmp_path, tmp_path / 'bag', run)


@pytest.mark.parametrize('raised', [KeyError('event'), ExperimentError('a node failed', 1)])
def test_children_are_stopped_on_any_exception(tmp_path, raised):
    seen = []

    def run(children, _events):
        seen.extend(children)
        assert all(child.process.poll() is None for child in children)
        raise raised

    with pytest.raises(type(raised)):
        _run_graph(tmp_path, run)
    assert [child.name for child in seen] == ['recorder', 'plant']
    assert all(child.process.poll() is not None for child in seen)
    assert (tmp_path / 'plant.log').exists()


def test_the_result_of_run_is_returned_and_the_children_left_to_it(tmp_path):
    def run(children, _events):
        for child in children:
            child.stop(0.5)
        return 'done'

    assert _run_graph(tmp_path, run) == 'done'
