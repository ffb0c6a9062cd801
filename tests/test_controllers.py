"""The controller protocol, the registry of controller specs, and a plugin in the loop."""

import math
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from cndsc_core import registry
from cndsc_core.builders import build_controller, build_plant
from cndsc_core.checks import ParameterError
from cndsc_core.controllers import ControllerError, DivergenceError, SampledController
from cndsc_core.reference import Sine
from cndsc_core.simulate import simulate_sampled

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = f'{ROOT / "examples" / "surface_law.py"}:SurfaceLaw'


class Proportional:
    """The least a controller needs: a step that returns u."""

    def __init__(self, order, gain=2.0):
        self.order, self.gain = order, gain

    def step(self, t, x, y_r, dy_r, dt):
        return -self.gain * (x[0] - y_r)


def test_a_bare_step_returning_u_runs_in_the_loop():
    plant = build_plant(1)
    loop = simulate_sampled(plant, Proportional(3), Sine(), 0.01, 0.001)
    assert loop.diagnostics == {}
    # u_k = -2 (x1(t_k) - sin t_k): computed here from the loop's own states
    assert_array_equal(loop.u, -2.0 * (loop.x[:, 0] - np.sin(loop.t)))


def test_diagnostics_come_from_the_mapping():
    class WithDiagnostics(Proportional):
        def step(self, t, x, y_r, dy_r, dt):
            return super().step(t, x, y_r, dy_r, dt), {'e1': x[0] - y_r, 'x1': x[0]}
    loop = simulate_sampled(build_plant(1), WithDiagnostics(3), Sine(), 0.01, 0.001)
    assert list(loop.diagnostics) == ['e1', 'x1']
    assert_array_equal(loop.diagnostics['x1'], loop.x[:, 0])


@pytest.mark.parametrize('result, message', [
    ((1.0, 2.0), 'step must return u or (u, diagnostics mapping), got a tuple of 2'),
    ((1.0, {}, 3), 'step must return u or (u, diagnostics mapping), got a tuple of 3'),
    ('fast', 'step must return u (a number)'),
    ((1.0, {'': 1.0}), 'diagnostic names must be non-empty strings'),
    ((1.0, {'e1': 'x'}), 'diagnostics must be numbers'),
])
def test_a_step_of_the_wrong_shape_names_the_controller(result, message):
    class Wrong:
        def step(self, t, x, y_r, dy_r, dt):
            return result
    with pytest.raises(ControllerError) as error:
        SampledController(Wrong()).step(0.0, [0.0], 0.0, 0.0, 0.001)
    assert str(error.value).startswith(f'Wrong: {message}')


def test_names_that_change_during_the_run_are_refused():
    class Changing:
        calls = 0

        def step(self, t, x, y_r, dy_r, dt):
            self.calls += 1
            return 0.0, {f'a{self.calls}': 1.0}
    sampled = SampledController(Changing())
    sampled.step(0.0, [0.0], 0.0, 0.0, 0.001)
    with pytest.raises(ControllerError, match=r"names changed at t = 0.001000 s \(from \['a1'\]"):
        sampled.step(0.001, [0.0], 0.0, 0.0, 0.001)


def test_non_finite_u_and_too_large_dt():
    class Nan:
        max_dt = 0.002

        def step(self, t, x, y_r, dy_r, dt):
            return math.nan
    sampled = SampledController(Nan(), name='nan_law')
    with pytest.raises(DivergenceError, match='u is nan at t = 0.000000 s'):
        sampled.step(0.0, [0.0], 0.0, 0.0, 0.001)
    with pytest.raises(ParameterError, match='dt: nan_law accepts at most 0.002 s'):
        sampled.step(0.0, [0.0], 0.0, 0.0, 0.003)
    with pytest.raises(ControllerError, match='has no method step'):
        SampledController(object())


def test_hold_defaults_to_steps_with_the_outputs_dropped():
    class Counting:
        def __init__(self):
            self.seen = []

        def step(self, t, x, y_r, dy_r, dt):
            self.seen.append(t)
            return 0.0
    law = Counting()
    SampledController(law).hold(0.5, [0.0], 0.0, 0.0, 3, 0.001)
    assert law.seen == [0.5, 0.5, 0.5]


def test_builtin_kinds_through_the_registry_equal_build_controller_bit_for_bit():
    plant = build_plant(3)
    for kind in ('dsc_pe', 'dsc_classic'):
        direct = simulate_sampled(plant, build_controller(kind, plant), Sine(), 0.3, 0.001)
        via = simulate_sampled(plant, registry.create(kind, order=3, example=3), Sine(), 0.3,
                               0.001)
        assert_array_equal(direct.u, via.u)
        assert_array_equal(direct.x, via.x)
        assert list(via.diagnostics) == list(direct.diagnostics)


def test_each_kind_declares_its_own_parameters():
    pe, classic = registry.resolve('dsc_pe'), registry.resolve('dsc_classic')
    assert {'beta', 'gamma_z'} <= set(pe.defaults())
    assert not {'beta', 'gamma_z'} & set(classic.defaults())
    with pytest.raises(ParameterError, match='beta: unknown parameter of controller dsc_classic'):
        registry.create('dsc_classic', order=3, beta=[5.0])


@pytest.mark.parametrize('kind', ['dsc_pe', 'dsc_classic'])
@pytest.mark.parametrize('order', [2, 4])
def test_dsc_runs_on_user_plants_of_order_2_and_4(kind, order):
    """One-value gains stand for every state; only the grid depends on n."""
    f = ['-x1'] + [f'x{i}' for i in range(1, order)]
    plant = build_plant(f=f, g=['1'] * order)
    counts = [c for i in range(1, order + 1) for c in [5] * i]
    controller = registry.create(kind, order=order, example=0, g=['1'] * order,
                                 grid_lower=[-2.0] * order, grid_upper=[2.0] * order,
                                 grid_counts=counts)
    loop = simulate_sampled(plant, controller, Sine(), 2.0, 0.001)
    assert np.all(np.isfinite(loop.u))
    assert np.sqrt(np.mean(loop.e1[loop.t >= 1.0] ** 2)) < 0.05
    assert len([n for n in loop.diagnostics if n.startswith('f_hat')]) == order


def test_known_gains_of_another_order_are_refused():
    with pytest.raises(ParameterError, match='example: its known gains are for n = 3, the '
                                             'plant has n = 2'):
        registry.create('dsc_pe', order=2, example=1)


def test_the_example_plugin_is_dsc_without_networks():
    """surface_law (f̂ = 0) against DSC-CLASSIC whose weights barely move (γ = 1e-300):
    the same surfaces and filters, so the same controls to rounding."""
    plant = build_plant(1)
    plugin = simulate_sampled(plant, registry.create(EXAMPLE, order=3), Sine(), 2.0, 0.001)
    frozen = build_controller('dsc_classic', plant, gamma=[1e-300])
    classic = simulate_sampled(plant, frozen, Sine(), 2.0, 0.001)
    assert_allclose(plugin.u, classic.u, rtol=1e-9, atol=1e-9)
    assert_allclose(plugin.diagnostics['e1'], classic.diagnostics['e1'], atol=1e-12)
    assert registry.resolve(EXAMPLE).name == 'surface_law'
    assert registry.resolve(EXAMPLE).defaults() == {'k': [20.0], 'alpha': [0.005]}


def test_plugin_parameters_reach_its_constructor():
    law = registry.create(EXAMPLE, order=2, k=[3.0, 4.0], alpha=[0.01])
    assert law.law.k == [3.0, 4.0] and law.max_dt == 0.005
    with pytest.raises(ParameterError, match='gain: unknown parameter of controller '
                                             'surface_law; known: k, alpha'):
        registry.create(EXAMPLE, order=2, gain=1.0)
    with pytest.raises(ControllerError, match='construction failed: ValueError: k needs 2'):
        registry.create(EXAMPLE, order=2, k=[1.0, 2.0, 3.0])


def test_module_class_specs_and_entry_points(monkeypatch, tmp_path):
    (tmp_path / 'my_laws.py').write_text(textwrap.dedent('''
        class Zero:
            PARAMETERS = [('bias', 0.0, 'constant u [N]')]
            def __init__(self, order, bias=0.0):
                self.bias = bias
            def step(self, t, x, y_r, dy_r, dt):
                return self.bias
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    spec = registry.resolve('my_laws:Zero')
    assert spec.name == 'zero' and spec.defaults() == {'bias': 0.0}
    assert registry.create('my_laws:Zero', order=1, bias=2.5).step(0, [0], 0, 0, 1)[0] == 2.5

    class EntryPoint:
        name = 'zero_law'

        def load(self):
            return sys.modules['my_laws'].Zero
    monkeypatch.setattr(registry, 'entry_points', lambda group: [EntryPoint()]
                        if group == registry.ENTRY_POINT_GROUP else [])
    assert registry.controller_names() == ['dsc_pe', 'dsc_classic', 'zero_law']
    assert registry.resolve('zero_law').name == 'zero_law'


@pytest.mark.parametrize('spec, message', [
    ('no_such_law', 'no_such_law: not a registered controller (known: dsc_pe, dsc_classic'),
    ('missing.py:Law', 'missing.py:Law: no such file missing.py'),
    ('json:Nothing', 'json:Nothing: no Nothing in json'),
    ('no_module_here:Law', 'no_module_here:Law: cannot import no_module_here'),
    ('json:__name__', 'json:__name__: __name__ is not a class or function'),
    ('json:JSONDecoder', 'json:JSONDecoder: JSONDecoder has no method step'),
    (':Law', ':Law: expected PATH.py:CLASS or module:CLASS'),
])
def test_bad_specs_get_one_line(spec, message):
    with pytest.raises(ControllerError) as error:
        registry.resolve(spec)
    assert str(error.value).startswith(message)
    assert '\n' not in str(error.value)


def test_a_file_that_does_not_load_is_named(tmp_path):
    broken = tmp_path / 'broken.py'
    broken.write_text('raise RuntimeError("boom")\n')
    with pytest.raises(ControllerError, match=r'broken.py does not load: RuntimeError: boom'):
        registry.resolve(f'{broken}:Law')


def test_a_file_spec_runs_its_module_once_until_the_file_changes(tmp_path):
    law = tmp_path / 'counted_law.py'
    law.write_text(textwrap.dedent('''
        import builtins
        builtins.cndsc_test_loads = getattr(builtins, 'cndsc_test_loads', 0) + 1

        class Law:
            gain = 1.0

            def __init__(self, order):
                pass

            def step(self, t, x, y_r, dy_r, dt):
                return -self.gain * (x[0] - y_r)
    '''))
    import builtins
    builtins.cndsc_test_loads = 0
    first = registry.resolve(f'{law}:Law').factory
    assert registry.resolve(f'{law}:Law').factory is first
    assert builtins.cndsc_test_loads == 1
    law.write_text(law.read_text().replace('gain = 1.0', 'gain = 2.0'))  # an edit: reloaded
    assert registry.resolve(f'{law}:Law').factory.gain == 2.0
    assert builtins.cndsc_test_loads == 2
    del builtins.cndsc_test_loads
