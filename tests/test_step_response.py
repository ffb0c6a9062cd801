"""Step references and the step-response metrics: the plain step, the metrics against
known responses, and the metrics of an in-process run of a step reference."""

import math

import numpy as np
import pytest

from cndsc_analysis.metrics import STEP_METRICS, step_of, step_response
from cndsc_analysis.reports import step_markdown
from cndsc_core.builders import reference_from_parameters
from cndsc_core.reference import FilteredStep, Step, StepChange
from cndsc_core.schema import REFERENCE_PARAMETERS
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.inprocess import run_inprocess

DT = 1e-4


def test_the_plain_step_jumps_at_t0_with_zero_derivative():
    step = Step(amplitude=0.5, step_time=1.0, offset=0.2)
    assert step(0.999) == (0.2, 0.0) and step(1.0) == (0.7, 0.0) and step(5.0) == (0.7, 0.0)
    assert step.step_change() == StepChange(1.0, 0.2, 0.7)
    assert FilteredStep(2.0, 0.5, 3.0, 1.0).step_change() == StepChange(0.5, 1.0, 3.0)
    defaults = {name: p.default for name, p in REFERENCE_PARAMETERS.items()}
    built = reference_from_parameters({**defaults, 'kind': 'step', 'amplitude': 2.0})
    assert built(1.0) == (2.0, 0.0)


def test_step_of_reads_the_reference_parameters():
    assert step_of({'kind': 'step', 'amplitude': 0.5, 'step_time': 1.0, 'offset': 0.0}) == \
        StepChange(1.0, 0.0, 0.5)
    assert step_of({'kind': 'sine', 'amplitude': 1.0}) is None and step_of(None) is None


def test_a_first_order_response_by_hand():
    # y = A (1 - exp(-(t - t0)/T)) from t0 = 1 s: rise T ln 9, settling T ln 50, no overshoot
    t = np.arange(0, 6.0 + DT / 2, DT)
    T, amplitude = 0.4, 2.0
    y = np.where(t >= 1.0, amplitude * (1 - np.exp(-(t - 1.0) / T)), 0.0)
    m = step_response(t, y, StepChange(1.0, 0.0, amplitude))
    assert m['step_rise_time_s'] == pytest.approx(T * math.log(9), abs=2 * DT)
    assert m['step_settling_time_s'] == pytest.approx(T * math.log(50), abs=2 * DT)
    assert m['step_overshoot_pct'] == 0.0
    assert m['step_steady_state_error'] == pytest.approx(amplitude * math.exp(-5.0 / T))


def test_an_underdamped_response_has_the_textbook_overshoot():
    zeta, wn = 0.3, 5.0
    t = np.arange(0, 10.0, DT)
    wd = wn * math.sqrt(1 - zeta ** 2)
    y = -1.0 * (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2)
                                              * np.sin(wd * t)))  # a step down by 1
    m = step_response(t, y, StepChange(0.0, 0.0, -1.0))
    expected = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2))
    assert m['step_overshoot_pct'] == pytest.approx(expected, rel=1e-3)
    assert 4 / (zeta * wn) * 0.7 < m['step_settling_time_s'] < 4 / (zeta * wn) * 1.3


def test_an_output_that_never_settles_or_rises_gives_none():
    t = np.arange(0, 2.0, 0.01)
    m = step_response(t, 0.05 * np.ones_like(t), StepChange(0.5, 0.0, 1.0))
    assert m['step_rise_time_s'] is None and m['step_settling_time_s'] is None
    assert m['step_steady_state_error'] == pytest.approx(0.95)
    assert all(value is None for value in step_response(t, t, StepChange(0, 1, 1)).values())


def test_an_in_process_step_run_reports_the_step_metrics(tmp_path):
    run = run_inprocess(ExperimentSpec(example=1, controller='dsc_pe', duration=4.0,
                                       out=tmp_path / 'r', reference='step'))
    m = run.metrics
    assert m['step_rise_time_s'] is not None and m['step_rise_time_s'] < 0.5
    assert m['step_settling_time_s'] is not None and abs(m['step_steady_state_error']) < 0.01
    # the loop's t_k = k·dt against the recorded stamps k·dt [ns]: the same to rounding
    assert step_response(run.loop.t, run.loop.x[:, 0], StepChange(1.0, 0.0, 0.5)) == \
        pytest.approx({key: m[key] for key, _ in STEP_METRICS}, abs=1e-12)
    sine = run_inprocess(ExperimentSpec(example=1, controller='dsc_pe', duration=0.2,
                                        out=tmp_path / 's'))
    assert 'step_rise_time_s' not in sine.metrics
    text = step_markdown(m, StepChange(1.0, 0.0, 0.5))
    assert '## Step response' in text and 'overshoot [%]' in text
    assert step_markdown(m, None) == ''
