"""The driver's start-up gate and progress pacing (cndsc_runtime.start_gate), ROS-free."""

from pathlib import Path

import pytest

from cndsc_core.checks import GraphFault
from cndsc_runtime.start_gate import PROGRESS_PERIOD_S, Progress, StartGate

ROOT = Path(__file__).resolve().parents[1]
NEEDED = {'/clock': 4, '/plant/state': 2, '/plant/truth': 1}
ALL_MATCHED = dict(NEEDED)


def plant_gate(roles=('reference', 'controller', 'recorder'), timeout=60.0, created_at=100.0):
    return StartGate(NEEDED, roles, timeout, created_at)


def test_opens_only_when_matched_and_every_role_announced():
    gate = plant_gate()
    assert not gate.is_open(100.1, ALL_MATCHED)
    gate.announced('reference')
    gate.announced('controller')
    assert not gate.is_open(100.2, ALL_MATCHED)
    gate.announced('recorder')
    assert not gate.is_open(100.3, {**ALL_MATCHED, '/clock': 3})
    assert not gate.is_open(100.3, {'/clock': 4, '/plant/state': 2})  # a count not given
    assert gate.is_open(100.4, ALL_MATCHED)
    assert gate.is_open(100.4, {'/clock': 5, '/plant/state': 2, '/plant/truth': 1})


def test_repeated_and_unknown_announcements_change_nothing():
    gate = plant_gate(roles=('controller',))
    gate.announced('controller')
    gate.announced('controller')
    gate.announced('bogus')
    assert gate.waiting_for == set()
    assert gate.is_open(101.0, ALL_MATCHED)


def test_no_roles_and_no_subscriptions_needed_opens_at_once():
    assert StartGate({'/reference': 0}, [], 1.0, 0.0).is_open(0.0, {'/reference': 0})


def test_waits_until_the_timeout_then_names_the_missing_roles():
    gate = plant_gate()
    gate.announced('reference')
    assert not gate.is_open(160.0, {})  # exactly start_timeout: still waiting
    with pytest.raises(GraphFault) as fault:
        gate.is_open(160.01, {})
    assert str(fault.value) == ('graph not matched within start_timeout = 60.0 s; still '
                                'waiting for: controller (not ready), recorder (not ready), '
                                '/clock (0/4 matched), /plant/state (0/2 matched), '
                                '/plant/truth (0/1 matched)')


def test_with_every_role_in_the_fault_names_the_unmatched_publishers():
    gate = plant_gate(roles=())
    with pytest.raises(GraphFault) as fault:
        gate.is_open(200.0, {'/clock': 3, '/plant/state': 2})
    assert str(fault.value) == (
        'graph not matched within start_timeout = 60.0 s; still waiting for: '
        '/clock (3/4 matched), /plant/truth (0/1 matched)')


def test_the_fault_says_where_a_count_comes_from():
    gate = StartGate(NEEDED, (), 60.0, 100.0, {'/plant/state': '; 1 of them from outside'})
    with pytest.raises(GraphFault) as fault:
        gate.is_open(200.0, {**ALL_MATCHED, '/plant/state': 1})
    assert str(fault.value).endswith('still waiting for: /plant/state (1/2 matched; 1 of them '
                                     'from outside)')


def test_matched_in_time_opens_even_past_the_timeout():
    """A gate that could open opens: the timeout only ends a wait that is still short."""
    assert plant_gate(roles=()).is_open(1000.0, ALL_MATCHED)


def test_progress_is_due_at_once_then_once_per_period():
    progress = Progress()
    assert progress.period == PROGRESS_PERIOD_S == 0.5
    assert progress.due(10.0)
    assert not progress.due(10.0)
    assert not progress.due(10.49)
    assert progress.due(10.5)
    assert not progress.due(10.9)
    assert progress.due(11.2)  # the next is due a period after this report, not at 11.0
    assert not progress.due(11.6)
    assert progress.due(11.7)


def test_progress_due_at_time_zero():
    assert Progress(period=2.0).due(0.0)
