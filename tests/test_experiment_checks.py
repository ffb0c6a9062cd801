"""The experiment checks that run before any node starts (no processes)."""

import pytest

from cndsc_tools.experiment import ExperimentSpec, check_step_timeout, check_time_grid
from cndsc_tools.supervision import ExperimentError


@pytest.mark.parametrize('duration, rate, steps', [(20.0, 1000.0, 20000), (1.0, 1.0, 1),
                                                    (0.5, 2000.0, 1000), (3.0, 250.0, 750)])
def test_time_grid_gives_the_step_count(duration, rate, steps):
    assert check_time_grid(duration, rate) == steps


@pytest.mark.parametrize('duration, rate, message', [
    (0.0005, 1000.0, '--duration: 0.0005 s is not a whole number of steps at 1000.0 Hz'),
    (1.0000005, 1.0, '--duration: 1.0000005 s is not a whole number of steps'),  # the nodes' rule
    (float('nan'), 1000.0, '--duration: must be a finite number > 0 s'),
    (-1.0, 1000.0, '--duration: must be a finite number > 0 s'),
    (1.0, 0.5, '--rate: must be 1..1e+06 Hz (got 0.5)'),
    (1.0, float('inf'), '--rate: must be 1..1e+06 Hz'),
    (1.0, 3.0, '--rate: 1 s / 3.0 Hz is not a whole number of nanoseconds'),
])
def test_time_grid_refuses_with_one_line(duration, rate, message):
    with pytest.raises(ExperimentError) as error:
        check_time_grid(duration, rate)
    assert error.value.exit_code == 2
    assert str(error.value).startswith(message)
    assert '\n' not in str(error.value)


@pytest.mark.parametrize('value', [0.0, 0.005, 3601.0, float('nan')])
def test_step_timeout_outside_the_nodes_range_is_refused(value):
    with pytest.raises(ExperimentError, match='--step-timeout: must be 0.01..3600 s') as error:
        check_step_timeout(value)
    assert error.value.exit_code == 2


def test_the_spec_checks_the_step_timeout_before_anything_runs(tmp_path):
    spec = ExperimentSpec(example=1, controller='dsc_pe', duration=1.0, out=tmp_path / 'run',
                          step_timeout=0.0)
    with pytest.raises(ExperimentError, match='--step-timeout'):
        spec.check()
    assert not (tmp_path / 'run').exists()
    assert ExperimentSpec(example=1, controller='dsc_pe', duration=1.5, out=tmp_path / 'r',
                          rate=500.0).resolve().steps == 750
