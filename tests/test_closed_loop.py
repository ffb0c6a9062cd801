"""Sampled loop vs the continuous-time truth, and the paper's claim DSC-PE < DSC-CLASSIC."""

import functools

import numpy as np
import pytest
from numpy.testing import assert_allclose

from cndsc_core.builders import build_controller, build_plant
from cndsc_core.reference import Sine
from cndsc_core.simulate import rk4_step, simulate_continuous, simulate_sampled, tracking_metrics

DURATION = 20.0
DT = 0.001
#: The continuous-time truth covers the first 6.3 s: one period of y_r = sin t and the whole
#: transient, where the sampled loop's largest deviations from it lie (those of the 20 s run
#: are all in there); its RK45 integration is most of the test's time.
TRUTH_STEPS = 6300


@functools.cache
def sampled(example, kind):
    plant = build_plant(example)
    return simulate_sampled(plant, build_controller(kind, plant), Sine(), DURATION, DT)


@pytest.mark.parametrize('kind', ['dsc_pe', 'dsc_classic'])
@pytest.mark.parametrize('example', [1, 2, 3])
def test_sampled_loop_matches_continuous_reference(example, kind):
    # Truth: plant + controller states as one ODE, solve_ivp RK45 (the paper's ODE45).
    plant = build_plant(example)
    run = sampled(example, kind)
    t, e1, x = (values[:TRUTH_STEPS + 1] for values in (run.t, run.e1, run.x))
    truth = simulate_continuous(plant, build_controller(kind, plant), Sine(), t[-1], t)
    assert_allclose(truth.t, t, rtol=0, atol=0)
    rms_loop = tracking_metrics(t, e1)['rms_e1']
    rms_truth = tracking_metrics(truth.t, truth.e1)['rms_e1']
    assert abs(rms_loop / rms_truth - 1) < 0.02
    # And the trajectories themselves agree closely, not just their RMS.
    assert np.max(np.abs(e1 - truth.e1)) < 0.1 * np.max(np.abs(truth.e1))
    after_transient = t >= 0.2  # x2 rises steeply in the first 0.1 s
    assert_allclose(x[after_transient, 1], truth.x[after_transient, 1], atol=1e-2)


@pytest.mark.parametrize('example', [1, 2, 3])
def test_dsc_pe_tracks_better_than_dsc_classic(example):
    # The paper's claim (Figs. 1, 4, 7), with a margin: PE's RMS e1 at most 80 % of CLASSIC's.
    # Measured here: ratios 0.56, 0.46, 0.43 for examples 1, 2, 3.
    pe = tracking_metrics(*(lambda r: (r.t, r.e1))(sampled(example, 'dsc_pe')))
    classic = tracking_metrics(*(lambda r: (r.t, r.e1))(sampled(example, 'dsc_classic')))
    assert pe['rms_e1'] < 0.8 * classic['rms_e1']
    assert pe['max_abs_e1_after_1s'] < classic['max_abs_e1_after_1s']


@pytest.mark.parametrize('example', [1, 2, 3])
def test_tracking_error_is_small(example):
    # Bounded tracking (Theorem 1): after the transient |e1| stays below 2 % of |y_r| max.
    for kind in ('dsc_pe', 'dsc_classic'):
        metrics = tracking_metrics(sampled(example, kind).t, sampled(example, kind).e1)
        assert metrics['max_abs_e1_after_1s'] < 0.02


def test_composite_estimator_learns_f():
    # DSC-PE's f̂_1 follows f_1 = x1³ in example 1 better than DSC-CLASSIC's (Fig. 3).
    late = slice(10000, None)
    errors = {}
    for kind in ('dsc_pe', 'dsc_classic'):
        run = sampled(1, kind)
        errors[kind] = np.sqrt(np.mean((run.diagnostics['f_hat1'][late] - run.f[late, 0]) ** 2))
    assert errors['dsc_pe'] < errors['dsc_classic']


def test_rk4_step_against_solve_ivp():
    from scipy.integrate import solve_ivp

    plant = build_plant(3)
    x0 = np.array([0.3, -0.2, 0.4])
    exact = solve_ivp(lambda t, x: plant.dynamics(t, x, 0.7), (0, 0.01), x0, rtol=1e-12,
                      atol=1e-14).y[:, -1]
    assert_allclose(rk4_step(plant, 0.0, x0, 0.7, 0.01), exact, atol=1e-11)
    assert_allclose(rk4_step(plant, 0.0, x0, 0.7, 0.01, substeps=4), exact, atol=1e-13)


def test_sampled_loop_records_every_step():
    run = sampled(2, 'dsc_pe')
    assert run.x.shape == (20001, 3)
    assert run.t[-1] == pytest.approx(20.0)
    assert_allclose(run.f[:, 0], 2 * run.x[:, 0] ** 2 * np.sin(run.x[:, 0]), rtol=1e-12)
    assert set(run.diagnostics) >= {'e1', 'f_hat3', 'w_norm2', 'z_nn1', 'x_hat3'}
