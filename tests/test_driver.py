"""The driver's start-up gate and progress pacing (cndsc_runtime.driver), ROS-free."""

from pathlib import Path

import pytest

from cndsc_core import protocol
from cndsc_core.checks import GraphFault
from cndsc_runtime.driver import (
    PROGRESS_PERIOD_S,
    Driver,
    Progress,
    StartGate,
    StepTimeoutFault,
    check_step_timeout,
)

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
    assert not +gate.waiting_for
    assert gate.is_open(101.0, ALL_MATCHED)


def test_a_role_listed_twice_waits_for_two_announcements():
    gate = plant_gate(roles=('controller', 'controller'))
    gate.announced('controller')
    assert not gate.is_open(101.0, ALL_MATCHED)
    gate.announced('controller')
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


def test_the_driver_reports_started_progress_and_done_once():
    events = []
    driver = Driver(plant_gate(roles=()), steps=10, rate_hz=100.0, report=events.append,
                    step_timeout=0.5, period=1.0)
    assert not driver.progress_due(100.0)  # nothing is due before the start
    assert not driver.try_start(100.0, {**ALL_MATCHED, '/clock': 0})
    assert driver.try_start(100.5, ALL_MATCHED) and driver.started
    assert not driver.try_start(100.6, ALL_MATCHED)  # once
    assert events == [protocol.Started(steps=10, rate_hz=100.0)]
    assert driver.progress_due(100.6) and not driver.progress_due(101.5)
    driver.report_progress(100.6, 3)
    driver.report_progress(100.7, 4, since=100.6)  # the real-time plant's clock starts at u_0
    assert events[1:] == [protocol.Progress(step=3, sim_time=0.03, wall_time=100.6 - 100.5),
                          protocol.Progress(step=4, sim_time=0.04, wall_time=100.7 - 100.6)]
    assert driver.finish(102.5, realtime={'fresh': 1.0})
    assert not driver.finish(103.0)
    assert events[3:] == [protocol.Done(steps=10, wall_time=2.0, realtime={'fresh': 1.0})]


def test_the_step_timeout_names_the_step_and_counts_from_the_last_send():
    driver = Driver(plant_gate(roles=()), 10, 100.0, lambda event: None, step_timeout=0.5)
    driver.check_timeout(1e9, 'step 0')  # nothing sent yet: nothing awaited
    driver.sent(10.0)
    driver.check_timeout(10.5, 'step 0')
    with pytest.raises(StepTimeoutFault, match=r'^no /control for step 0 \(t = 0.000000 s\) '
                       r'within step_timeout = 0.5 s$') as raised:
        driver.check_timeout(10.6, 'step 0 (t = 0.000000 s)')
    assert raised.value.kind == 'step_timeout' and isinstance(raised.value, GraphFault)
    check_step_timeout(5.0, 1.0, None, 'step 1')  # no timeout at all
    with pytest.raises(KeyError, match='step 2'):  # the fault class given is raised
        check_step_timeout(5.0, 1.0, 2.0, 'step 2', fault=KeyError)
