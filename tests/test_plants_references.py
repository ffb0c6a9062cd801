"""Plant definitions (2)/(46) and reference signals with exact derivatives."""

import math
import re

import numpy as np
import pytest
from numpy.testing import assert_allclose

from cndsc_core.builders import build_plant
from cndsc_core.checks import ParameterError
from cndsc_core.plants import StrictFeedbackPlant
from cndsc_core.reference import FilteredStep, Sine, SumOfSines, make_reference


def test_examples_match_the_papers_table():
    x = np.array([0.3, -0.7, 1.1])
    x1, x2, x3 = x
    f2 = [2 * x1 ** 2 * math.sin(x1), x1 ** 2 + x1 * x2 + x2 * math.cos(x1),
          x1 * x3 + x2 ** 2 + x3 * math.sin(x2)]
    assert_allclose(build_plant(1).f(x), [x1 ** 3, x1 ** 2 + x2 ** 2, 0.0])
    assert_allclose(build_plant(1).g(x), [1, 1, 1])
    assert_allclose(build_plant(2).f(x), f2)
    assert_allclose(build_plant(3).f(x), f2)
    assert_allclose(build_plant(3).g(x), [1 + x1 ** 2, 2, 1 + x1 ** 2 + x2 ** 2])


def test_dynamics_is_strict_feedback():
    plant = build_plant(3)
    x, u = np.array([0.3, -0.7, 1.1]), 0.25
    f, g = plant.f(x), plant.g(x)
    assert_allclose(plant.dynamics(0.0, x, u),
                    [f[0] + g[0] * x[1], f[1] + g[1] * x[2], f[2] + g[2] * u])


def per_function_rates(plant, xs, u):
    """(2)/(46) one f_i and g_i call at a time: the path a plant of callables takes."""
    drives = xs[1:] + [u]
    return [plant._f[i](*xs[:i + 1]) + plant._g[i](*xs[:i + 1]) * drives[i]
            for i in range(plant.order)]


@pytest.mark.parametrize('plant', [build_plant(1), build_plant(2), build_plant(3),
                                   build_plant(3, g_factor=(1.5, 1.0, 0.5)),
                                   StrictFeedbackPlant(['-x1 / 3', 2.5], ['1 + pi', 1]),
                                   StrictFeedbackPlant(['x1  # a comment', 'x2'],
                                                       ['1', '2 # two'])],
                         ids=['example1', 'example2', 'example3', 'g_factor', 'numbers',
                              'comments'])
def test_fused_rates_and_truth_equal_the_functions_bit_for_bit(plant):
    # Expression plants compile (2)/(46), the truth and the known gains into one function
    # each (cndsc_core.plants._fused, _fused_gains); they must not change a single bit.
    assert None not in (plant._rate, plant._truth, plant._gains)
    rng = np.random.default_rng(7)
    for xs, u in zip(rng.uniform(-3.0, 3.0, (200, plant.order)).tolist(),
                     rng.uniform(-50.0, 50.0, 200).tolist()):
        assert plant.derivative_list(xs, u) == per_function_rates(plant, xs, u)
        assert plant.truth_list(xs) == plant.f(xs).tolist() + plant.g(xs).tolist()
        gains = plant.g_list(xs)
        assert gains == [float(g(*xs[:i + 1])) for i, g in enumerate(plant._g)]
        assert all(type(value) is float for value in gains)


def test_a_plant_of_callables_keeps_the_per_function_path():
    plant = StrictFeedbackPlant([lambda x1: -x1, 'x1 * x2'], ['1', lambda x1, x2: 2.0])
    assert plant._rate is None and plant._truth is None and plant._gains is None
    assert plant.derivative_list([1.0, 2.0], 3.0) == [-1.0 + 2.0, 2.0 + 6.0]
    assert plant.truth_list([1.0, 2.0]) == [-1.0, 2.0, 1, 2.0]
    assert plant.g_list([1.0, 2.0]) == [1.0, 2.0]


def test_callables_are_accepted():
    plant = StrictFeedbackPlant([lambda x1: -x1, lambda x1, x2: x1 * x2], [1.0, '2'])
    assert_allclose(plant.dynamics(0.0, np.array([1.0, 2.0]), 3.0), [-1 + 2, 2 + 6])


@pytest.mark.parametrize('f, g, message', [
    (['x1', 'x1 + x3'], ['1', '1'], "f[1] (f_2): unknown name 'x3'"),
    (['x1 +', 'x2'], ['1', '1'], 'f[0] (f_1): cannot parse'),
    (['__import__("os")', 'x2'], ['1', '1'], 'f[0] (f_1): only the listed functions'),
    (['x1.real', 'x2'], ['1', '1'], 'f[0] (f_1): Attribute is not allowed'),
    (['x1', 'x2'], ['1', '0'], 'g[1] (g_2): known gain is zero'),
    (['x1', 'x2'], ['1', 'x1'], 'g[1] (g_2): known gain is zero at x=[0.0, 0.0]'),
    (['log(x1 - 5)', 'x2'], ['1', '1'], 'f[0] (f_1): evaluation at x=[0.0, 0.0] failed'),
    (['x1'], ['1'], 'order n = len(f) must be >= 2 (got 1)'),
    (['x1', 'x2'], ['1'], 'needs one gain per state'),
    ([lambda x1, x2: x1, 'x2'], ['1', '1'], 'f[0] (f_1): a callable must take exactly x1..x1'),
    (['x1', 'x2'], ['1', None], 'g[1] (g_2): must be an expression string or a callable'),
    (['1e308 * 1e308', 'x2'], ['1', '1'], 'f[0] (f_1): not finite'),
])
def test_bad_plant_definitions_are_rejected(f, g, message):
    with pytest.raises(ParameterError, match=re.escape(message)):
        StrictFeedbackPlant(f, g)


def test_unknown_example():
    message = 'example: must be 1, 2, 3, or 0 for f/g given (got 4)'
    with pytest.raises(ParameterError, match=re.escape(message)):
        build_plant(4)


@pytest.mark.parametrize('signal', [
    Sine(), Sine(amplitude=0.5, frequency=3.0, phase=0.2, offset=0.1),
    SumOfSines([1.0, 0.3], [1.0, 4.0], [0.0, 1.0]),
    FilteredStep(amplitude=0.5, step_time=1.0, bandwidth=3.0),
])
def test_reference_derivative_is_exact(signal):
    h = 1e-6
    for t in np.linspace(0.013, 6.013, 37):  # not exactly on the step time
        numeric = (signal(t + h)[0] - signal(t - h)[0]) / (2 * h)
        assert signal(t)[1] == pytest.approx(numeric, abs=1e-6)


def test_paper_reference_is_sin_t():
    assert Sine()(0.7) == pytest.approx((math.sin(0.7), math.cos(0.7)))


def test_filtered_step_settles_smoothly():
    step = FilteredStep(amplitude=2.0, step_time=0.5, bandwidth=4.0)
    assert step(0.5) == (0.0, 0.0)
    assert step(10.0)[0] == pytest.approx(2.0, abs=1e-12)
    assert step(0.5 + 1e-9)[1] == pytest.approx(0.0, abs=1e-6)  # continuous derivative


@pytest.mark.parametrize('kind, params, message', [
    ('square', {},
     "reference.kind: must be one of sine, sum_of_sines, filtered_step, step (got 'square')"),
    ('sine', {'frequency': 0.0}, 'reference.frequency: must be > 0 (got 0.0)'),
    ('sine', {'amplitude': float('nan')}, 'reference.amplitude: must be finite (got nan)'),
    ('sum_of_sines', {'amplitudes': [1, 2], 'frequencies': [1]}, 'reference.frequencies: needs 2'),
    ('filtered_step', {'step_time': -1.0}, 'reference.step_time: must be >= 0 (got -1.0)'),
    ('sine', {'period': 1.0}, "reference (sine): "),
])
def test_bad_reference_parameters(kind, params, message):
    with pytest.raises(ParameterError, match=re.escape(message)):
        make_reference(kind, **params)
