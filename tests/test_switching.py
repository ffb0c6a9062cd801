"""Several controllers in one run, without ROS: the roster, the schedule, the hand-over
rules, the plant's input stage, the in-process bank, and the run's bad input."""

from pathlib import Path

import numpy as np
import pytest

from cndsc_core.checks import ParameterError
from cndsc_core.switching import (
    Bank,
    Command,
    ControlMixer,
    Member,
    Roster,
    Selector,
    Slot,
    Switch,
    Transfer,
    parse_switches,
    read_notice,
    takeover_notice,
)
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.inprocess import run_inprocess
from cndsc_tools.supervision import ExperimentError

ROSTER = Roster((Member('classic', 'active'), Member('pe', 'standby'),
                 Member('spy', 'shadow'), Member('safe', 'fallback')))


def test_roster_round_trips_its_parameter_and_refuses_a_bad_one():
    assert Roster.from_parameter(ROSTER.parameter()) == ROSTER
    assert (ROSTER.active, ROSTER.fallback) == ('classic', 'safe')
    for entries, why in ((['a=active', 'a=shadow'], 'named twice'),
                         (['a=active', 'b=boss'], "role 'boss'"),
                         (['a=shadow'], 'exactly one active'),
                         (['a=active', 'b=fallback', 'c=fallback'], 'at most one fallback'),
                         (['a'], 'not NAME=ROLE')):
        with pytest.raises(ParameterError, match=why):
            Roster.from_parameter(entries)


def test_transfer_parses_its_three_forms_and_names_a_bad_one():
    assert Transfer.parse('none') == Transfer()
    assert Transfer.parse('warm').kind == 'warm'
    blend = Transfer.parse('blend:0.25')
    assert (blend.kind, blend.blend_s, blend.blend_steps(1e-3), blend.text()) == (
        'blend', 0.25, 250, 'blend:0.25')
    for text in ('blend', 'blend:0', 'blend:-1', 'blend:x', 'warm:1', 'cold'):
        with pytest.raises(ParameterError, match='^transfer: '):
            Transfer.parse(text)


@pytest.mark.parametrize('entry, why', [
    ('0.5=nobody', "no controller named 'nobody'"),
    ('0.0005=pe', 'not on the step grid'),
    ('2.5=pe', 'outside the run'),
    ('0=pe', 'outside the run'),
    ('0.5=safe', 'the fallback'),
    ('0.5=classic', 'already in command'),
    ('half=pe', 'not T=NAME'),
])
def test_a_bad_switch_is_one_line_naming_the_entry(entry, why):
    with pytest.raises(ParameterError, match=why):
        parse_switches([entry], 1e-3, 2000, ROSTER, Transfer())


def test_switch_times_increase_and_warm_goes_to_a_shadow_only():
    assert parse_switches(['0.5=pe', '1=spy'], 1e-3, 2000, ROSTER, Transfer()) == (
        Switch(500, 'pe'), Switch(1000, 'spy'))
    with pytest.raises(ParameterError, match='must increase'):
        parse_switches(['1=pe', '0.5=spy'], 1e-3, 2000, ROSTER, Transfer())
    with pytest.raises(ParameterError, match='warm switches to a shadow only'):
        parse_switches(['1=pe'], 1e-3, 2000, ROSTER, Transfer('warm'))


def test_selector_lands_a_switch_on_its_step_and_ramps_a_blend():
    selector = Selector(ROSTER, (Switch(3, 'pe'),), Transfer('blend', 0.004), 1e-3)
    commands = [selector.command(k) for k in range(9)]
    assert [c.token for c in commands] == ['classic'] * 3 + ['classic>pe'] * 4 + ['pe'] * 2
    assert [c.weight for c in commands[3:7]] == [0.0, 0.25, 0.5, 0.75]
    assert commands[4].mix({'classic': 1.0, 'pe': 5.0}) == 2.0
    assert selector.events == [{'step': 3, 'time_s': 0.003, 'from': 'classic', 'to': 'pe',
                                 'transfer': 'blend:0.004', 'cause': 'scheduled'}]


def test_a_live_switch_is_refused_with_its_reason_when_it_cannot_land():
    selector = Selector(ROSTER, dt=1e-3)
    selector.command(10)
    assert selector.schedule('pe', 5)[:2] == (False, 'step 5 is past (step 10 is published)')
    assert not selector.schedule('nobody', 20)[0]
    assert 'fallback' in selector.schedule('safe', 20)[1]
    assert selector.schedule('pe', None) == (True, '', 11)
    assert selector.command(11).names == ('pe',)


def test_fail_over_hands_the_step_to_the_fallback_or_says_there_is_none():
    selector = Selector(ROSTER, dt=1e-3)
    selector.command(0)
    assert selector.fail_over(0, 'classic', 'it raised') == 'safe'
    assert selector.command(1).names == ('safe',)
    assert selector.fail_over(1, 'safe', 'it raised too') is None
    alone = Roster((Member('a', 'active'), Member('b', 'shadow')))
    assert Selector(alone).fail_over(0, 'a', 'x') is None


def test_slot_feeds_resets_and_routes_by_the_token():
    standby, shadow = Slot('pe', 'standby', Transfer()), Slot('spy', 'shadow', Transfer())
    assert standby.decide('classic') == Slot('x', 'standby', Transfer()).decide('y')
    assert not standby.decide('classic').feed
    assert standby.decide('pe').commands  # first activation: a fresh law, nothing to reset
    assert shadow.decide('classic').feed and not shadow.decide('classic').commands
    promoted = shadow.decide('spy')
    assert (promoted.feed, promoted.commands, promoted.reset) == (True, True, True)  # 'none'
    warm = Slot('spy', 'shadow', Transfer('warm'))
    warm.decide('classic')
    assert not warm.decide('spy').reset
    fallback = Slot('safe', 'fallback', Transfer())
    fallback.decide('classic')
    assert not fallback.decide('safe').reset  # a take-over is warm by design
    back = Slot('classic', 'active', Transfer('warm'))
    back.decide('classic')
    back.decide('pe')  # switched away: not fed, stale
    assert back.decide('classic').reset


def test_mixer_waits_for_every_named_command_and_refuses_an_unnamed_one():
    selector = Selector(ROSTER, (Switch(1, 'pe'),), Transfer('blend', 0.002), 1e-3)
    mixer = ControlMixer(selector, realtime=False, period_ns=1_000_000)
    assert mixer.announce(0) == 'classic'
    assert mixer.receive('classic', 0, 3.0) == (0, 3.0)
    assert mixer.announce(1_000_000) == 'classic>pe'
    assert mixer.receive('pe', 1_000_000, 9.0) is None
    assert mixer.receive('classic', 1_000_000, 1.0) == (1_000_000, 1.0)  # w = 0 at k_s
    mixer.announce(2_000_000)
    with pytest.raises(ValueError, match='spy is not commanding'):
        mixer.receive('spy', 2_000_000, 0.0)
    assert mixer.take_over(2_000_000, 'classic', 'died') == 'safe'
    assert mixer.named(2_000_000) == ('safe',)
    assert read_notice(takeover_notice('classic', 'safe', 'x: y')) == ('classic', 'safe', 'x: y')


def law(gain, fail_at=None):
    """A proportional law whose step ``fail_at`` raises; its factory."""
    class Law:
        diagnostic_names = ('k',)

        def __init__(self):
            self.k = 0

        def hold(self, *args):
            pass

        def step(self, t, x, y_r, dy_r, dt):
            self.k += 1
            if fail_at is not None and self.k > fail_at:
                raise RuntimeError('broke')
            return -gain * (x[0] - y_r), [float(self.k)]
    return Law


def test_bank_runs_the_roster_as_the_graph_does():
    roster = Roster((Member('a', 'active'), Member('b', 'standby'), Member('s', 'shadow'),
                     Member('f', 'fallback')))
    bank = Bank(roster, {'a': law(1.0, fail_at=4), 'b': law(2.0), 's': law(3.0),
                         'f': law(4.0)}, (Switch(2, 'b'),), Transfer(), 1.0, 8)
    x = [1.0]
    us = [bank.step(float(k), x, 0.0, 0.0, 1.0)[0] for k in range(6)]
    assert us[:2] == [-1.0, -1.0] and us[2:4] == [-2.0, -2.0]
    answers = {name: bank.answers[name][0][:6] for name in 'absf'}
    assert np.isnan(answers['b'][:2]).all() and np.isnan(answers['a'][2:]).all()
    assert answers['s'] == [-3.0] * 6 and answers['f'] == [-4.0] * 6
    assert bank.tokens[:4] == ['a', 'a', 'b', 'b']


def test_bank_fails_over_on_the_very_step_and_a_shadow_that_fails_is_fed_no_more():
    roster = Roster((Member('a', 'active'), Member('s', 'shadow'), Member('f', 'fallback')))
    bank = Bank(roster, {'a': law(1.0, fail_at=3), 's': law(3.0, fail_at=1),
                         'f': law(4.0)}, dt=1.0, steps=5)
    us = [bank.step(float(k), [1.0], 0.0, 0.0, 1.0)[0] for k in range(5)]
    assert us == [-1.0, -1.0, -1.0, -4.0, -4.0]
    assert [(f['step'], f['name']) for f in bank.failures] == [(1, 's'), (3, 'a')]
    assert bank.selector.events[0]['cause'] == 'RuntimeError: broke'
    without = Bank(Roster((Member('a', 'active'), Member('s', 'shadow'))),
                   {'a': law(1.0, fail_at=1), 's': law(2.0)}, dt=1.0, steps=3)
    without.step(0.0, [1.0], 0.0, 0.0, 1.0)
    with pytest.raises(RuntimeError, match='broke'):
        without.step(1.0, [1.0], 0.0, 0.0, 1.0)


def test_command_token_joins_the_names():
    assert Command(('a', 'b'), 0.5).token == 'a>b'


SPEC = dict(example=1, controller='dsc_classic', duration=1.0, out=Path('/nonexistent/run'))


@pytest.mark.parametrize('fields, why', [
    (dict(switches=('0.5=dsc_pe',)), '--switch: needs a second controller'),
    (dict(standby=('dsc_pe',), switches=('0.5=nobody',)), "--switch: 0.5=nobody: no controller"),
    (dict(standby=('dsc_pe',), switches=('0.0005=dsc_pe',)), 'not on the step grid'),
    (dict(standby=('dsc_pe',), switches=('3=dsc_pe',)), 'outside the run'),
    (dict(shadows=('dsc_classic',)), 'dsc_classic is the active one already'),
    (dict(standby=('dsc_pe', 'dsc_pe')), 'another controller of the run already'),
    (dict(fallback='no_such_law'), '--fallback: no_such_law: '),
    (dict(standby=('bad name=dsc_pe',)), 'NAME must be a node name'),
    (dict(standby=('dsc_pe',), transfer='blend'), '--transfer: '),
    (dict(standby=('dsc_pe',), transfer='warm', switches=('0.5=dsc_pe',)),
     'warm switches to a shadow only'),
])
def test_bad_controller_options_are_one_line_naming_the_option(fields, why):
    with pytest.raises(ExperimentError, match=why) as caught:
        ExperimentSpec(**SPEC, **fields).resolve(output=False)
    assert caught.value.exit_code == 2 and '\n' not in str(caught.value)


def test_an_external_controller_hosts_no_other_controllers():
    spec = ExperimentSpec(**{**SPEC, 'controller': None}, controller_command='true',
                          standby=('dsc_pe',))
    with pytest.raises(ExperimentError, match='not a lifecycle node'):
        spec.resolve(output=False)


def test_a_member_named_apart_from_its_kind_gets_its_kinds_presets():
    run = ExperimentSpec(**SPEC, shadows=('pe2=dsc_pe',)).resolve(output=False)
    parameters = run.node_parameters()
    assert parameters['pe2']['controller'] == 'dsc_pe'
    assert parameters['pe2']['beta'] == [5.0, 5.0, 5.0]  # example 1's DSC-PE preset
    assert parameters['plant']['controllers'] == ['dsc_classic=active:dsc_classic',
                                                 'pe2=shadow:dsc_pe']


def test_in_process_shadow_changes_nothing_and_a_switch_lands_on_its_step():
    plain = run_inprocess(ExperimentSpec(**SPEC)).loop
    shadowed = run_inprocess(ExperimentSpec(**SPEC, shadows=('dsc_pe',))).loop
    np.testing.assert_array_equal(plain.u, shadowed.u)
    switched = run_inprocess(ExperimentSpec(**SPEC, standby=('dsc_pe',),
                                            switches=('0.5=dsc_pe',))).loop
    np.testing.assert_array_equal(plain.u[:500], switched.u[:500])
    assert not np.array_equal(plain.u[500:], switched.u[500:])


def test_a_controller_may_not_take_the_name_of_a_graph_node():
    with pytest.raises(ExperimentError, match='plant is a node of the graph already'):
        ExperimentSpec(**SPEC, shadows=('plant=dsc_classic',)).resolve(output=False)
