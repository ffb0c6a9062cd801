"""DSC-PE / DSC-CLASSIC laws against independent transcriptions of the paper's equations."""

import math
import re

import numpy as np
import pytest
from numpy.testing import assert_allclose

from cndsc_core.builders import build_controller, build_plant
from cndsc_core.checks import ParameterError
from cndsc_core.dsc import DivergenceError, DscGains
from cndsc_core.reference import Sine
from cndsc_core.simulate import simulate_sampled


class Transcription:
    """A literal, loop-per-equation transcription of docs/design/equations.md for n = 3.

    Written independently of cndsc_core.dsc (scalar Python, one node at a time). With
    ``gains_known=False`` it is Section IV's form (9)-(35) (g_i = 1 hard-wired); otherwise
    Remark 9's (47)-(51) with g_i from the plant.
    """

    def __init__(self, plant, bank, composite, gains_known):
        self.plant, self.bank, self.composite, self.gains_known = plant, bank, composite, \
            gains_known
        self.k, self.gam, self.dl = [20.0] * 3, [10.0] * 3, [0.001] * 3
        self.alpha = {2: 0.005, 3: 0.005}
        self.beta, self.gz = [5.0] * 3, [1.0] * 3
        self.w = [np.zeros(net.size) for net in bank.networks]
        self.started = False

    def theta(self, i, x):
        net = self.bank.networks[i]
        values = []
        for center in net.centers:  # one node at a time, on purpose
            d2 = sum((x[a] - center[a]) ** 2 for a in range(i + 1))
            values.append(math.exp(-d2 / (2 * net.sigma ** 2))
                          / (math.sqrt(2 * math.pi) * net.sigma) ** (i + 1))
        return np.array(values)

    def step(self, x, yr, dyr, dt):
        g = self.plant.g(x) if self.gains_known else np.ones(3)
        th = [self.theta(i, x) for i in range(3)]
        fh = [float(self.w[i] @ th[i]) for i in range(3)]
        e1 = x[0] - yr
        x2d = (-fh[0] - self.k[0] * e1 + dyr) / g[0]
        if not self.started:
            self.x2c, self.z, self.xh = x2d, [0.0, 0.0, 0.0], list(x)
        dx2c = (x2d - self.x2c) / self.alpha[2]
        e2 = x[1] - self.x2c
        x3d = (-fh[1] - self.k[1] * e2 - g[0] * e1 + dx2c) / g[1]
        if not self.started:
            self.x3c, self.started = x3d, True
        dx3c = (x3d - self.x3c) / self.alpha[3]
        e3 = x[2] - self.x3c
        u = (-fh[2] - self.k[2] * e3 - g[1] * e2 + dx3c) / g[2]
        z1, z2, z3 = self.z
        dz1 = -self.k[0] * z1 + g[0] * z2 + g[0] * (self.x2c - x2d)
        dz2 = -self.k[1] * z2 - g[0] * z1 + g[1] * z3 + g[1] * (self.x3c - x3d)
        dz3 = -self.k[2] * z3 - g[1] * z2
        e = [e1, e2, e3]
        nu = [e1 - z1, e2 - z2, e3 - z3]
        znn = [x[i] - self.xh[i] for i in range(3)]
        drive = [x[1], x[2], u]
        dxh = [fh[i] + g[i] * drive[i] + self.beta[i] * znn[i] for i in range(3)]
        for i in range(3):
            if self.composite:
                dw = self.gam[i] * ((nu[i] + self.gz[i] * znn[i]) * th[i] - self.dl[i] * self.w[i])
            else:
                dw = self.gam[i] * e[i] * th[i] - self.gam[i] * self.dl[i] * self.w[i]
            self.w[i] = self.w[i] + dt * dw
        self.x2c += dt * dx2c
        self.x3c += dt * dx3c
        self.z = [z1 + dt * dz1, z2 + dt * dz2, z3 + dt * dz3]
        self.xh = [self.xh[i] + dt * dxh[i] for i in range(3)]
        return u, {'e': e, 'f_hat': fh, 'nu': nu, 'z': [z1, z2, z3], 'z_nn': znn}


def run_both(example, kind, gains_known, steps=400, dt=0.001):
    plant = build_plant(example)
    controller = build_controller(kind, plant)
    literal = Transcription(plant, controller.bank, kind == 'dsc_pe', gains_known)
    reference = Sine()
    x = np.array([0.1, -0.2, 0.05])
    us, literal_us = [], []
    for k in range(steps):
        t = k * dt
        yr, dyr = reference(t)
        u, diag = controller.step(t, x, yr, dyr, dt)
        u_lit, diag_lit = literal.step(x, yr, dyr, dt)
        us.append(u)
        literal_us.append(u_lit)
        assert_allclose([diag[f'e{i}'] for i in (1, 2, 3)], diag_lit['e'], rtol=1e-9, atol=1e-12)
        assert_allclose([diag[f'f_hat{i}'] for i in (1, 2, 3)], diag_lit['f_hat'],
                        rtol=1e-9, atol=1e-12)
        if kind == 'dsc_pe':
            for name in ('nu', 'z', 'z_nn'):
                assert_allclose([diag[f'{name}{i}'] for i in (1, 2, 3)], diag_lit[name],
                                rtol=1e-9, atol=1e-12)
        x = x + dt * plant.dynamics(t, x, u)
    return np.array(us), np.array(literal_us), controller, literal


@pytest.mark.parametrize('kind', ['dsc_pe', 'dsc_classic'])
@pytest.mark.parametrize('example', [1, 2])
def test_remark9_form_with_unit_gains_equals_section_iv(example, kind):
    us, literal_us, controller, literal = run_both(example, kind, gains_known=False)
    assert_allclose(us, literal_us, rtol=1e-9, atol=1e-10)
    assert_allclose(controller.state.w, np.concatenate(literal.w), rtol=1e-9, atol=1e-12)
    assert np.abs(controller.state.w).max() > 1e-3  # the weights did adapt


@pytest.mark.parametrize('kind', ['dsc_pe', 'dsc_classic'])
def test_known_gain_form_matches_remark9_transcription(kind):
    us, literal_us, controller, literal = run_both(3, kind, gains_known=True)
    assert_allclose(us, literal_us, rtol=1e-9, atol=1e-10)
    assert_allclose(controller.state.w, np.concatenate(literal.w), rtol=1e-9, atol=1e-12)


def test_transcription_would_notice_a_missing_gain():
    # Guard on the guard: with g_i != 1, Section IV's form differs from Remark 9's.
    with pytest.raises(AssertionError):
        run_both(3, 'dsc_pe', gains_known=False, steps=50)


def test_initialisation_from_first_measurement():
    plant = build_plant(1)
    controller = build_controller('dsc_pe', plant)
    x0 = [0.2, -0.1, 0.3]
    _, diag = controller.step(0.0, x0, 0.0, 1.0, 0.001)
    # ŵ(0) = 0 -> f̂ = 0; z(0) = 0; x̂(0) = x(0); e_2 = x_2 - x_2^d(0).
    assert [diag[f'f_hat{i}'] for i in (1, 2, 3)] == [0.0, 0.0, 0.0]
    assert [diag[f'z{i}'] for i in (1, 2, 3)] == [0.0, 0.0, 0.0]
    assert [diag[f'x_hat{i}'] for i in (1, 2, 3)] == x0
    x2d = -20 * 0.2 + 1.0
    assert diag['e2'] == pytest.approx(-0.1 - x2d)
    assert [diag[f'w_norm{i}'] for i in (1, 2, 3)] == [0.0, 0.0, 0.0]


@pytest.mark.parametrize('kind', ['dsc_pe', 'dsc_classic'])
def test_hold_integrates_skipped_samples_as_if_the_last_one_came_again(kind):
    """Real time: hold(..., m, dt) over m skipped samples leaves the law exactly where m
    repeated deliveries of the held sample would, and differs from not holding."""
    plant = build_plant(1)
    fed, held, frozen = (build_controller(kind, plant) for _ in range(3))
    sample = (0.0, [0.2, -0.1, 0.3], 0.0, 1.0)
    for law in (fed, held, frozen):
        law.step_values(*sample, 0.001)
    for k in (1, 2, 3):
        fed.step_values(k * 0.001, *sample[1:], 0.001)
    held.hold(*sample, 3, 0.001)
    after = (0.004, [0.21, -0.12, 0.28], 0.004, 1.0)
    u_fed, d_fed = fed.step_values(*after, 0.001)
    u_held, d_held = held.step_values(*after, 0.001)
    u_frozen, _ = frozen.step_values(*after, 0.001)
    assert u_held == u_fed and d_held == d_fed
    assert_allclose(held.state.pack(), fed.state.pack(), rtol=0, atol=0)
    assert u_frozen != u_fed  # the check would notice a hold that does nothing


def test_diagnostic_names():
    plant = build_plant(2)
    pe = build_controller('dsc_pe', plant)
    classic = build_controller('dsc_classic', plant)
    for prefix in ('e', 'f_hat', 'w_norm', 'nu', 'z', 'z_nn', 'x_hat'):
        assert all(f'{prefix}{i}' in pe.diagnostic_names for i in (1, 2, 3))
    assert 'nu1' not in classic.diagnostic_names
    assert 'e3' in classic.diagnostic_names


def test_higher_order_plant_runs():
    plant = build_plant(f=['x1', 'x1*x2', 'sin(x3)', '0.1*x4'], g=['1', '1', '1', '1'])
    controller = build_controller(
        'dsc_pe', plant, k=[10.0] * 4, gamma=[5.0] * 4, delta=[0.01] * 4, alpha=[0.005] * 3,
        beta=[5.0] * 4, gamma_z=[1.0] * 4, grid_lower=[-1] * 4, grid_upper=[1] * 4,
        grid_counts=[5, 3, 3, 3, 3, 3, 2, 2, 2, 2], sigma_scale=1.0)
    result = simulate_sampled(plant, controller, Sine(amplitude=0.2), 2.0, 0.001)
    assert np.all(np.isfinite(result.x))
    assert np.sqrt(np.mean(result.e1[500:] ** 2)) < 0.05


BAD_PARAMETERS = [
    ({'k': [20.0, -1.0, 20.0]}, 'k[1]: must be > 0 (got -1.0)'),
    ({'k': [20.0, 20.0]}, 'k: needs 3 values'),
    ({'gamma': [0.0] * 3}, 'gamma[0]: must be > 0 (got 0.0)'),
    ({'delta': [float('nan')] * 3}, 'delta[0]: must be finite (got nan)'),
    ({'alpha': [0.005, -0.005]}, 'alpha[1]: must be > 0 (got -0.005)'),
    ({'alpha': [0.005] * 3}, 'alpha: needs 2 values'),
    ({'beta': [5.0, float('inf'), 5.0]}, 'beta[1]: must be finite (got inf)'),
    ({'gamma_z': [1.0, 1.0, -2.0]}, 'gamma_z[2]: must be > 0 (got -2.0)'),
    ({'sigma_scale': -1.0}, 'sigma_scale: must be > 0 (got -1.0)'),
    ({'grid_counts': [21, 7, 7]}, 'grid_counts: needs 6 integers for n = 3'),
    ({'grid_counts': [21, 7, 0, 7, 7, 3]}, 'network2.counts[1]: must be an integer >= 1 (got 0)'),
    ({'grid_lower': [-1.0, -3.0]}, 'grid_lower: needs 3 values'),
    ({'grid_upper': [1.0, -5.0, 5.0]}, 'grid_upper[1]: must be > grid_lower[1] = -3.0 (got -5.0)'),
    ({'kappa': 1.0}, 'kappa: unknown parameter of dsc_pe'),
]


@pytest.mark.parametrize('parameters, message', BAD_PARAMETERS)
def test_bad_controller_parameters_name_the_parameter(parameters, message):
    with pytest.raises(ParameterError, match=re.escape(message)):
        build_controller('dsc_pe', build_plant(1), **parameters)


def test_unknown_controller_kind():
    with pytest.raises(ParameterError, match=re.escape("controller: must be one of dsc_pe, "
                                                       "dsc_classic (got 'pid')")):
        build_controller('pid', build_plant(1))


@pytest.mark.parametrize('dt, message', [
    (0.003, 'dt: must be <= 0.5 × min(alpha) = 0.0025 s for the command filters (got 0.003)'),
    (0.0, 'dt: must be > 0 (got 0.0)'),
    (float('nan'), 'dt: must be finite (got nan)'),
])
def test_sample_period_checked_against_alpha(dt, message):
    controller = build_controller('dsc_classic', build_plant(1))
    with pytest.raises(ParameterError, match=re.escape(message)):
        controller.step(0.0, [0.0, 0.0, 0.0], 0.0, 1.0, dt)


def test_order_must_be_at_least_two():
    with pytest.raises(ParameterError, match=re.escape('order: must be an integer >= 2 (got 1)')):
        DscGains(order=1)


def test_divergence_is_reported():
    plant = build_plant(f=['0', '0'], g=['1', '1'])
    controller = build_controller(
        'dsc_classic', plant, k=[20.0] * 2, gamma=[10.0] * 2, delta=[0.001] * 2,
        alpha=[0.005], grid_lower=[-1, -1], grid_upper=[1, 1], grid_counts=[3, 3, 3])
    with pytest.raises(DivergenceError, match='u is nan'):
        controller.step(0.0, [float('nan'), 0.0], 0.0, 1.0, 0.001)
