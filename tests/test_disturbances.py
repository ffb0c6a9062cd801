"""Disturbance models (cndsc_core.disturbances) and the in-process loop under them, ROS-free.

Reference values are derived by hand from the model definitions in the module docstring
(step, sine and impulse signals; delay and drop semantics); the random draws are checked
by their statistics and by reproducibility from the seed.
"""

import math

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from cndsc_controller.pairing import PairingFault, StepPairing
from cndsc_core.builders import build_controller, build_plant
from cndsc_core.checks import ParameterError
from cndsc_core.disturbances import Disturbances, Link, parse_input_disturbance
from cndsc_core.reference import Sine
from cndsc_core.simulate import simulate_sampled

DT = 0.001


def realise(steps=1000, order=3, **parameters):
    return Disturbances.from_parameters(**parameters).realise(order, steps, DT)


def test_default_settings_are_inactive_and_change_nothing():
    plant = build_plant(1)
    bare = simulate_sampled(plant, build_controller('dsc_pe', plant), Sine(), 1.0, DT)
    off = simulate_sampled(plant, build_controller('dsc_pe', plant), Sine(), 1.0, DT,
                           disturbances=Disturbances.from_parameters())
    assert not Disturbances.from_parameters().active and off.link is None
    assert_array_equal(bare.u, off.u)


def test_deterministic_signals_by_hand():
    d = realise(steps=10, input_disturbance=['step:amplitude=0.5,time=0.004',
                                             'impulse:amplitude=2,time=0.0065']).input
    # step from t_4 on; the impulse in the step [t_6, t_7) that holds t = 6.5 ms
    assert_array_equal(d, [0, 0, 0, 0, 0.5, 0.5, 2.5, 0.5, 0.5, 0.5, 0.5])
    sine = realise(steps=4, input_disturbance=['sine:amplitude=2,frequency=100,phase=0.5']
                   ).input
    assert sine == pytest.approx([2 * math.sin(100 * k * DT + 0.5) for k in range(5)],
                                 rel=1e-15)


def test_noise_has_its_std_and_the_seed_fixes_it():
    a = realise(steps=200_000, noise_std=[1e-3, 2e-3, 0.0], seed=7)
    b = realise(steps=200_000, noise_std=[1e-3, 2e-3, 0.0], seed=7)
    c = realise(steps=200_000, noise_std=[1e-3, 2e-3, 0.0], seed=8)
    assert_array_equal(a.noise, b.noise)
    assert not np.array_equal(a.noise, c.noise)
    assert a.noise.std(axis=0) == pytest.approx([1e-3, 2e-3, 0.0], rel=0.01)
    assert np.all(np.abs(a.noise.mean(axis=0)) < 2e-5)
    broadcast = realise(steps=10, noise_std=[1e-3], seed=7)
    assert broadcast.noise.shape == (11, 3) and np.all(broadcast.noise.std(axis=0) > 0)


def test_band_limited_noise_keeps_its_std_and_is_correlated_as_its_filter():
    cutoff = 5.0
    d = realise(steps=400_000, input_disturbance=[f'noise:std=0.3,cutoff={cutoff}'],
                seed=1).input
    white = realise(steps=400_000, input_disturbance=['noise:std=0.3'], seed=1).input
    assert d.std() == pytest.approx(0.3, rel=0.03) and white.std() == pytest.approx(0.3,
                                                                                    rel=0.01)
    lag1 = np.corrcoef(d[:-1], d[1:])[0, 1]
    assert lag1 == pytest.approx(math.exp(-2 * math.pi * cutoff * DT), abs=1e-3)
    assert abs(np.corrcoef(white[:-1], white[1:])[0, 1]) < 0.01


def test_drops_have_their_rate_and_never_the_first_state():
    r = realise(steps=100_000, drop_prob=0.2, control_drop_prob=0.1, seed=3)
    assert not r.state_dropped[0]
    assert r.state_dropped.mean() == pytest.approx(0.2, abs=0.005)
    assert r.control_dropped.mean() == pytest.approx(0.1, abs=0.005)
    other = realise(steps=100_000, drop_prob=0.2, control_drop_prob=0.1, seed=4)
    assert not np.array_equal(r.state_dropped, other.state_dropped)


def test_state_delay_delivers_the_sample_measured_d_steps_before():
    link = Link(realise(steps=10, delay_steps=2))
    got = [link.deliver(k, [float(k), 0.0, 0.0])[0] for k in range(6)]
    assert got == [0.0, 0.0, 0.0, 1.0, 2.0, 3.0]  # the sample of step 0 before that


def test_control_delay_and_drops_hold_the_last_arrived_control():
    link = Link(realise(steps=10, control_delay_steps=1))
    applied = []
    for k, u in enumerate([10.0, 11.0, 12.0, 13.0]):
        link.receive(k, u)
        applied.append(link.apply(k)[0])
    assert applied == [0.0, 10.0, 11.0, 12.0]  # 0 before any control arrived
    dropping = realise(steps=10, control_drop_prob=0.5, seed=2)
    link = Link(dropping)
    held, arrivals = 0.0, []
    for k in range(11):
        link.receive(k, float(k))
        u, d, arrived = link.apply(k)
        if not dropping.control_dropped[k]:
            held = float(k)
        arrivals.append(arrived)
        assert u == held and d == 0.0
    assert arrivals == [None if dropping.control_dropped[k] else k for k in range(11)]


@pytest.mark.parametrize('parameters, message', [
    ({'noise_std': [-1e-3]}, 'noise_std[0]: must be >= 0 (got -0.001)'),
    ({'noise_std': [float('nan')]}, 'noise_std[0]: must be finite'),
    ({'noise_std': []}, 'noise_std: needs one value'),
    ({'drop_prob': 1.0}, 'drop_prob: must be in [0, 1) (got 1.0)'),
    ({'drop_prob': -0.1}, 'drop_prob: must be in [0, 1) (got -0.1)'),
    ({'control_drop_prob': 1.5}, 'control_drop_prob: must be in [0, 1) (got 1.5)'),
    ({'delay_steps': -1}, 'delay_steps: must be a whole number >= 0 (got -1)'),
    ({'control_delay_steps': 1.5}, 'control_delay_steps: must be a whole number >= 0'),
    ({'seed': -3}, 'seed: must be a whole number >= 0 (got -3)'),
    ({'input_disturbance': ['square:amplitude=1']}, "input_disturbance[0]: unknown kind "
                                                    "'square'"),
    ({'input_disturbance': ['step:amplitude=1']}, 'step needs time'),
    ({'input_disturbance': ['sine:amplitude=1,freq=2']}, "'freq=2' is not key=value with "
                                                         'a key of sine'),
    ({'input_disturbance': ['noise:std=-1']}, 'std must be >= 0 (got -1.0)'),
    ({'input_disturbance': ['noise:std=1,cutoff=0']}, 'cutoff must be > 0 Hz'),
    ({'input_disturbance': ['step:amplitude=x,time=1']}, 'amplitude: must be a number'),
    ({'input_disturbance': ['step:amplitude=1,time=1,time=2']}, 'time given twice'),
])
def test_bad_settings_name_the_parameter(parameters, message):
    with pytest.raises(ParameterError) as error:
        Disturbances.from_parameters(**parameters)
    assert message in str(error.value) and '\n' not in str(error.value)


def test_noise_of_the_wrong_length_is_refused_at_realisation():
    with pytest.raises(ParameterError, match=r'noise_std: needs one value or one per state, '
                                             r'n = 3 \(got 2\)'):
        realise(noise_std=[1e-3, 1e-3])


def test_specs_round_trip_through_the_parameters():
    settings = Disturbances.from_parameters(
        noise_std=[1e-3], input_disturbance=['step:amplitude=0.5,time=5', 'noise:std=0.1'],
        delay_steps=2, drop_prob=0.1, seed=4)
    assert Disturbances.from_parameters(**settings.parameters()) == settings
    assert parse_input_disturbance('sine:amplitude=1,frequency=2').spec() == \
        'sine:amplitude=1,frequency=2'


def test_model_mismatch_scales_the_true_g_only():
    nominal, scaled = build_plant(3), build_plant(3, g_factor=[1.5, 1.0, 0.5])
    x = np.array([0.3, -0.2, 0.1])
    assert_array_equal(scaled.f(x), nominal.f(x))
    assert scaled.g(x) == pytest.approx(nominal.g(x) * [1.5, 1.0, 0.5], rel=1e-15)
    assert build_plant(3, g_factor=[1.0]).g_definitions == nominal.g_definitions
    with pytest.raises(ParameterError, match=r'g_factor\[1\]: must be finite and nonzero'):
        build_plant(3, g_factor=[1.0, 0.0, 1.0])
    # the controller keeps the nominal g: the loop differs from the matched one
    runs = [simulate_sampled(p, build_controller('dsc_pe', nominal), Sine(), 1.0, DT)
            for p in (nominal, scaled)]
    assert not np.array_equal(runs[0].u, runs[1].u)


def test_a_dropped_state_is_held_by_the_controller_and_sends_nothing():
    plant = build_plant(1)
    settings = Disturbances.from_parameters(drop_prob=0.3, seed=5)
    loop = simulate_sampled(plant, build_controller('dsc_pe', plant), Sine(), 1.0, DT,
                            disturbances=settings)
    dropped = loop.link['state_dropped']
    assert 250 < dropped.sum() < 350
    assert np.all(np.isnan(loop.u[dropped])) and np.all(np.isfinite(loop.u[~dropped]))
    assert np.all(np.isnan(loop.link['measured'][dropped]))
    # with no control delay or drops, a control arrives exactly at the answered steps
    assert_array_equal(loop.link['control_arrived'], ~dropped)
    held = np.flatnonzero(dropped & np.roll(~dropped, 1))[0]  # applied = the u before
    assert loop.link['u_applied'][held] == loop.u[held - 1]


def test_drops_in_lockstep_pairing_are_held_steps_not_faults():
    period = 1_000_000
    pairing = StepPairing(period, 3, step_timeout=1.0, state_drops=True)
    assert pairing.add_state(0, [0.0] * 3, 0.0) is None
    assert pairing.add_reference(0, [0.0], [1.0], 0.0).skipped == 0
    pairing.add_reference(period, [0.1], [1.0], 0.0)  # its state is dropped
    pairing.add_reference(2 * period, [0.2], [1.0], 0.0)
    pair = pairing.add_state(2 * period, [0.2] * 3, 0.0)
    assert pair.skipped == 1 and pair.held.t == 0.0 and not pairing.references
    assert pairing.add_reference(period, [0.1], [1.0], 0.0) is None  # late: ignored
    pairing.check_timeout(100.0)  # a reference without its state is no fault here
    pairing.add_state(3 * period, [0.3] * 3, 0.0)
    with pytest.raises(PairingFault, match='no /reference for t = 0.003000 s'):
        pairing.check_timeout(100.0)
    strict = StepPairing(period, 3, step_timeout=1.0)
    strict.add_state(0, [0.0] * 3, 0.0)
    strict.add_reference(0, [0.0], [1.0], 0.0)
    strict.add_state(2 * period, [0.0] * 3, 0.0)
    with pytest.raises(PairingFault, match='does not follow 0.000000000 s by one period'):
        strict.add_reference(2 * period, [0.0], [1.0], 0.0)
