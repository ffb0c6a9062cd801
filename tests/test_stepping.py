"""The plant's steppers (cndsc_plant.stepping) on synthetic wall times, no ROS."""


import numpy as np
import pytest
from numpy.testing import assert_array_equal

from cndsc_core.builders import build_controller, build_plant
from cndsc_core.disturbances import Disturbances, Link
from cndsc_core.reference import Sine
from cndsc_core.simulate import rk4_step, simulate_sampled
from cndsc_core.timebase import seconds
from cndsc_plant.stepping import (
    ClockSchedule,
    DivergenceFault,
    LockstepStepper,
    PlantFault,
    RealtimeStepper,
    StaleControlFault,
    StepTimeoutFault,
)

PERIOD_NS = 1_000_000  # 1 kHz
DT = seconds(PERIOD_NS)
X0 = (0.5, -0.25, 0.125)


def stepper(kind, example=3, steps=20, x0=X0, **options):
    plant = build_plant(example) if isinstance(example, int) else build_plant(0, *example)
    return kind(plant, np.array(x0, dtype=float), PERIOD_NS, steps, **options)


#: f_1 = x1^5 from x1(0) = 3 escapes in finite time (step 5 at 1 kHz).
ESCAPING = (['x1**5', '0', '0'], ['1', '1', '1'])


# --------------------------------------------------------------------------- /clock schedule


def clock_steps(period, published):
    schedule = ClockSchedule(period)
    return [k for k in published if schedule.due(k)]


def test_clock_at_the_first_published_step_at_or_past_each_multiple():
    # Real time: steps 1, 3, 6, 9 are never published.
    assert clock_steps(3, [0, 2, 4, 5, 7, 8, 10, 11, 12]) == [0, 4, 7, 10, 12]
    # A gap over two multiples (3 and 6) gives one /clock, at 7; the next is at 9.
    assert clock_steps(3, [0, 7, 8, 9]) == [0, 7, 9]


# --------------------------------------------------------------------------- lockstep


def run_lockstep(plant_stepper, controls):
    """Feed u_0, u_1, ... as /control of each step; returns x(t_k) of every step."""
    plant_stepper.start(0.0)
    xs = [plant_stepper.x]
    clocks = [plant_stepper.state_sent(0.0)]
    for u in controls:
        assert plant_stepper.control(plant_stepper.ns, [u], 0.0)
        xs.append(plant_stepper.x)
        clocks.append(plant_stepper.state_sent(0.0))
    return xs, clocks


@pytest.mark.parametrize('substeps', [1, 4])
def test_lockstep_integrates_exactly_as_rk4_step(substeps):
    plant_stepper = stepper(LockstepStepper, substeps=substeps)
    controls = [3.0 * np.sin(k) for k in range(10)]
    xs, _ = run_lockstep(plant_stepper, controls)
    x = np.array(X0)
    for k, u in enumerate(controls):
        x = rk4_step(plant_stepper.plant, k * DT, x, u, DT, substeps)
        assert np.array_equal(xs[k + 1], x), k
    assert plant_stepper.k == 10 and not np.array_equal(xs[-1], xs[0])


def test_lockstep_closed_loop_equals_simulate_sampled_bitwise():
    # What the graph does: the controller answers x(t_k) with u_k, the stepper integrates.
    steps = 30
    plant_stepper = stepper(LockstepStepper, steps=steps, x0=(0.0, 0.0, 0.0))
    controller = build_controller('dsc_pe', plant_stepper.plant)
    reference = Sine()
    plant_stepper.start(0.0)
    us, truth = [], []
    while True:
        plant_stepper.state_sent(0.0)
        truth.append(plant_stepper.truth())
        t_k = plant_stepper.k * DT
        u, _ = controller.step_values(t_k, plant_stepper.x, *reference(t_k), DT)
        us.append(u)
        if not plant_stepper.control(plant_stepper.ns, [u], 0.0):
            break
        if plant_stepper.k == 3:
            x_3 = plant_stepper.x
    loop = simulate_sampled(plant_stepper.plant, build_controller('dsc_pe', plant_stepper.plant),
                            reference, steps * DT, DT)
    assert np.array_equal(x_3, loop.x[3])
    assert np.array_equal(plant_stepper.x, loop.x[steps])
    assert np.array_equal(us, loop.u)
    assert np.array_equal(truth, np.hstack([loop.f, loop.g]))
    assert plant_stepper.done and np.max(np.abs(loop.u)) > 1.0


@pytest.mark.parametrize('period, expected', [(1, list(range(8))), (3, [0, 3, 6])])
def test_lockstep_clock_with_the_states(period, expected):
    _, clocks = run_lockstep(stepper(LockstepStepper, clock_period_steps=period), [0.0] * 7)
    assert [k for k, clock in enumerate(clocks) if clock] == expected


def test_lockstep_finishes_at_step_n_and_refuses_more():
    plant_stepper = stepper(LockstepStepper, steps=3)
    run_lockstep(plant_stepper, [0.1, 0.2, 0.3])
    assert not plant_stepper.done and plant_stepper.awaiting_control
    assert plant_stepper.control(3 * PERIOD_NS, [0.4], 0.0) is False  # u_N: never applied
    assert plant_stepper.done and not plant_stepper.awaiting_control and plant_stepper.k == 3
    with pytest.raises(PlantFault, match='stamped 0.003000000 s while waiting for step 3'):
        plant_stepper.control(3 * PERIOD_NS, [0.4], 0.0)


def test_lockstep_control_before_the_start_is_a_fault():
    with pytest.raises(PlantFault) as fault:
        stepper(LockstepStepper).control(0, [0.0], 0.0)
    assert str(fault.value) == ('/control stamped 0.000000000 s while waiting for step -1 '
                                '(t = -0.001000000 s)')


def test_lockstep_control_of_another_step_is_a_fault():
    plant_stepper = stepper(LockstepStepper)
    run_lockstep(plant_stepper, [0.0, 0.0])
    with pytest.raises(PlantFault) as fault:
        plant_stepper.control(3 * PERIOD_NS, [0.0], 0.0)  # step 2 skipped
    assert str(fault.value) == ('/control stamped 0.003000000 s while waiting for step 2 '
                                '(t = 0.002000000 s)')
    assert plant_stepper.k == 2


@pytest.mark.parametrize('effort', [[float('inf')], [], [1.0, 2.0]])
def test_lockstep_control_without_one_finite_u_is_a_fault(effort):
    plant_stepper = stepper(LockstepStepper)
    plant_stepper.start(0.0)
    with pytest.raises(PlantFault) as fault:
        plant_stepper.control(0, effort, 0.0)
    assert str(fault.value) == (f'/control of step 0 has effort {effort}; expected one '
                                'finite value u')
    assert np.array_equal(plant_stepper.x, X0) and plant_stepper.k == 0


def test_lockstep_step_timeout_with_a_fake_clock():
    plant_stepper = stepper(LockstepStepper, step_timeout=0.5)
    run_lockstep(plant_stepper, [0.0])
    plant_stepper.state_sent(10.0)  # x(t_1) left at 10 s
    plant_stepper.check_timeout(10.5)
    with pytest.raises(PlantFault) as fault:
        plant_stepper.check_timeout(10.6)
    assert str(fault.value) == ('no /control for step 1 (t = 0.001000 s) within '
                                'step_timeout = 0.5 s')


def test_divergence_is_a_fault_at_the_step_and_keeps_the_last_state():
    logged = []
    plant_stepper = stepper(LockstepStepper, example=ESCAPING, x0=(3.0, 0.0, 0.0),
                            log=logged.append)
    with pytest.raises(PlantFault) as fault:
        run_lockstep(plant_stepper, [0.0] * 20)
    assert str(fault.value).startswith('state diverged at step 5 (t = 0.005000 s): x = [')
    assert str(fault.value).endswith('-> [nan, nan, nan] under u = 0.0')
    assert logged == ["f_i or g_i failed integrating step 4: (34, 'Numerical result out of "
                      "range')"]
    assert plant_stepper.k == 4 and np.all(np.isfinite(plant_stepper.x))


# --------------------------------------------------------------------------- real time


def test_realtime_clock_starts_when_u0_arrives():
    plant_stepper = stepper(RealtimeStepper, step_timeout=0.5)
    plant_stepper.start(99.0)
    plant_stepper.state_sent(99.0)
    assert plant_stepper.awaiting_control and not plant_stepper.ticking
    with pytest.raises(PlantFault, match='no /control for step 0'):
        plant_stepper.check_timeout(99.6)  # u_0 has a timeout
    assert plant_stepper.control(0, [0.5], 99.25) is False
    assert plant_stepper.ticking and not plant_stepper.awaiting_control
    assert plant_stepper.started_at == 99.25
    assert plant_stepper.stats.latencies == [0.25]


def test_realtime_due_steps_skipped_periods_and_fresh_stale_accounting():
    plant_stepper = stepper(RealtimeStepper, steps=10)
    plant_stepper.start(99.0)
    plant_stepper.state_sent(99.0)
    u = {0: 0.5, 1: -0.75, 3: 1.25}
    plant_stepper.control(0, [u[0]], 100.0)  # the clock starts: tick k at 100 + k ms
    assert plant_stepper.advance(100.0009) is False and plant_stepper.k == 0  # not yet due
    assert plant_stepper.wait_s(100.0009) == pytest.approx(0.0001)
    assert plant_stepper.advance(100.001)  # step 0 with u_0: fresh
    plant_stepper.state_sent(100.001)
    # No u_1 before tick 2, and tick 2 comes 1.5 periods late, at tick 3's time:
    # steps 1 and 2 are integrated with u_0 (stale), state 2 is never published.
    assert plant_stepper.advance(100.0035) and plant_stepper.k == 3
    plant_stepper.state_sent(100.0035)
    plant_stepper.control(PERIOD_NS, [u[1]], 100.0036)  # late: newer than u_0, kept
    plant_stepper.control(3 * PERIOD_NS, [u[3]], 100.0037)
    plant_stepper.control(PERIOD_NS, [9.0], 100.0038)  # older than u_3: ignored
    assert plant_stepper.newest_control == (3, u[3])
    assert plant_stepper.advance(100.0041) and plant_stepper.k == 4  # step 3 with u_3
    summary = plant_stepper.stats.summary()
    assert (summary['steps'], summary['stale_steps'], summary['overruns']) == (4, 2, 1)
    assert summary['fresh_control_ratio'] == 0.5
    assert summary['latency_max_us'] == pytest.approx(1e6)  # x(0) at 99 s, u_0 at 100 s
    x = np.array(X0)
    for k, u_k in enumerate([u[0], u[0], u[0], u[3]]):
        x = rk4_step(plant_stepper.plant, k * DT, x, u_k, DT)
    assert np.array_equal(plant_stepper.x, x)


def test_realtime_applies_zero_before_any_control_and_counts_it_stale():
    plant_stepper = stepper(RealtimeStepper)
    plant_stepper.start(0.0)
    plant_stepper.state_sent(0.0)
    plant_stepper.control(PERIOD_NS, [2.0], 0.0)  # not u_0: the clock does not start
    assert not plant_stepper.ticking
    plant_stepper.control(0, [1.0], 0.0)  # u_0 after u_1: starts, but u_1 stays newest
    assert plant_stepper.ticking and plant_stepper.newest_control == (1, 2.0)
    assert plant_stepper.advance(0.001)
    assert np.array_equal(plant_stepper.x, rk4_step(plant_stepper.plant, 0.0, X0, 2.0, DT))
    assert plant_stepper.stats.stale == 1 and plant_stepper.stats.fresh == 0


def test_realtime_stops_at_step_n_however_late_the_tick():
    plant_stepper = stepper(RealtimeStepper, steps=5)
    plant_stepper.start(0.0)
    plant_stepper.state_sent(0.0)
    plant_stepper.control(0, [0.0], 1.0)
    assert plant_stepper.advance(2.0)  # 1000 periods late: only N = 5 steps exist
    assert plant_stepper.k == 5 and plant_stepper.done and not plant_stepper.ticking
    assert plant_stepper.report()['realtime']['overruns'] == 4
    assert plant_stepper.report()['realtime']['steps'] == 5


def test_realtime_wait_is_the_time_to_the_next_tick():
    plant_stepper = stepper(RealtimeStepper)
    plant_stepper.start(0.0)
    plant_stepper.state_sent(0.0)
    plant_stepper.control(0, [0.0], 5.0)
    plant_stepper.advance(5.0012)  # k = 1; tick 2 at 5.002
    assert plant_stepper.wait_s(5.0012) == pytest.approx(0.0008)
    assert plant_stepper.wait_s(5.003) == 0.0  # already past: no negative wait


@pytest.mark.parametrize('ns, effort', [(1_500_000, [0.0]), (PERIOD_NS, [float('nan')]),
                                        (PERIOD_NS, [])])
def test_realtime_control_off_the_grid_or_not_one_finite_u_is_a_fault(ns, effort):
    plant_stepper = stepper(RealtimeStepper)
    plant_stepper.start(0.0)
    with pytest.raises(PlantFault) as fault:
        plant_stepper.control(ns, effort, 0.0)
    assert str(fault.value) == (f'/control stamped {ns} ns with effort {effort}: expected a '
                                'stamp on the step grid and one finite value u')


def test_realtime_divergence_carries_the_statistics():
    plant_stepper = stepper(RealtimeStepper, example=ESCAPING, x0=(3.0, 0.0, 0.0))
    plant_stepper.start(0.0)
    plant_stepper.state_sent(0.0)
    plant_stepper.control(0, [0.0], 0.0)
    with pytest.raises(PlantFault) as fault:
        plant_stepper.advance(0.1)
    message = str(fault.value)
    assert message.startswith('state diverged at step 5 (t = 0.005000 s)')
    assert "; real-time statistics so far: {'steps': 5, 'fresh_control_ratio': 0.2" in message


def test_only_the_realtime_stepper_keeps_timing():
    lock, real = stepper(LockstepStepper), stepper(RealtimeStepper)
    assert lock.live_timing() is None and lock.report() == {} and lock.stats is None
    real.start(0.0)
    real.state_sent(0.0)
    real.control(0, [0.0], 0.0002)
    assert real.live_timing()['latency_max_us'] == pytest.approx(200.0)
    assert not lock.ticking and lock.advance(100.0) is False


def answered_step_1():
    """A real-time stepper (watchdog 3 periods) whose clock started at 10 s on u_0: step 0
    integrated fresh, u_1 received in step 1's period."""
    plant_stepper = stepper(RealtimeStepper, steps=100, control_timeout_steps=3)
    plant_stepper.start(0.0)
    plant_stepper.state_sent(0.0)
    plant_stepper.control(0, [0.0], 10.0)
    assert plant_stepper.advance(10.001)
    plant_stepper.control(PERIOD_NS, [0.5], 10.0011)
    return plant_stepper


def test_realtime_watchdog_stops_at_the_first_tick_whose_control_is_older_than_the_limit():
    plant_stepper = answered_step_1()
    assert plant_stepper.advance(10.002)  # step 1 fresh; then the controller falls silent
    for tick in (3, 4, 5):  # steps 2, 3, 4 with u_1: 1, 2 and 3 periods old
        assert plant_stepper.advance(10.0 + tick * 0.001 + 1e-5)
    with pytest.raises(StaleControlFault) as fault:
        plant_stepper.advance(10.00601)  # step 5: 4 periods old
    assert plant_stepper.k == 5  # steps up to 4 were integrated, 5 was not
    assert str(fault.value) == (
        'stale control: step 5 (t = 0.005000 s) would apply the control of step 1, 4 periods '
        'old > control_timeout_steps = 3; last fresh step 1 (t = 0.001000 s); real-time '
        f'statistics so far: {plant_stepper.stats.brief()}')
    assert plant_stepper.stats.brief().startswith('6 steps, fresh 33.3 %')
    assert fault.value.statistics['last_fresh_step'] == 1
    assert StaleControlFault.kind == 'stale_control' and issubclass(StaleControlFault,
                                                                     PlantFault)


def test_realtime_watchdog_watches_the_steps_a_late_tick_catches_up_on():
    # The plant itself stalls for 11 periods: the tick integrates them with the control it
    # has, u_1, as long as u_1 is at most 3 periods old; step 5 would apply it 4 periods old.
    plant_stepper = answered_step_1()
    with pytest.raises(StaleControlFault) as fault:
        plant_stepper.advance(10.01201)
    assert plant_stepper.k == 5  # steps 1..4 were integrated, 5 was not
    assert 'step 5 (t = 0.005000 s) would apply the control of step 1, 4 periods old' in str(
        fault.value)
    assert plant_stepper.stats.brief().startswith('6 steps, fresh 33.3 %')


def test_realtime_a_late_tick_within_the_limit_catches_up():
    plant_stepper = answered_step_1()
    assert plant_stepper.advance(10.00401) and plant_stepper.k == 4  # steps 1..3 at once
    assert plant_stepper.stats.overruns == 2
    plant_stepper.control(4 * PERIOD_NS, [0.25], 10.0041)  # answered at once
    assert plant_stepper.advance(10.00501) and plant_stepper.k == 5  # step 4 fresh
    assert plant_stepper.stats.brief().startswith('5 steps, fresh 60.0 %')


def test_realtime_a_step_the_watchdog_stopped_is_applied_once_when_taken_over():
    # The plant node's take-over moves watch_from_step past k and calls advance again: the
    # stopped step is counted and goes through the link once, not twice.
    link = Link(Disturbances.from_parameters().realise(3, 100, DT))
    plant_stepper = stepper(RealtimeStepper, steps=100, control_timeout_steps=2, link=link)
    plant_stepper.start(0.0)
    plant_stepper.state_sent(0.0)
    plant_stepper.control(0, [0.5], 10.0)
    with pytest.raises(StaleControlFault):
        plant_stepper.advance(10.00501)  # step 3 would apply u_0, 3 periods old
    plant_stepper.watch_from_step = plant_stepper.k + 10
    assert plant_stepper.advance(10.00501) and plant_stepper.k == 5
    assert [record.ns // PERIOD_NS for record in plant_stepper.link_records] == [0, 1, 2, 3, 4]
    assert plant_stepper.stats.steps == 5
    free = stepper(RealtimeStepper, steps=100)
    free.start(0.0)
    free.state_sent(0.0)
    free.control(0, [0.5], 10.0)
    assert free.advance(10.00501)
    assert_array_equal(plant_stepper.x, free.x)  # the same u_0 over steps 0..4


def test_realtime_a_divergence_in_a_take_overs_unwatched_grace_says_so():
    for timeout, said in ((3, True), (0, False)):
        plant_stepper = stepper(RealtimeStepper, example=ESCAPING, x0=(3.0, 0.0, 0.0),
                                control_timeout_steps=timeout, watch_from_step=500)
        plant_stepper.start(0.0)
        plant_stepper.state_sent(0.0)
        plant_stepper.control(0, [0.0], 0.0)
        with pytest.raises(DivergenceFault) as fault:
            plant_stepper.advance(0.1)  # step 5 diverges, u_0 4 periods old: unwatched
        assert ('(in the grace after a take-over, unwatched until step 500)'
                in str(fault.value)) == said


def test_realtime_watchdog_off_and_lockstep_never_stop_on_age():
    off = stepper(RealtimeStepper, steps=50, control_timeout_steps=0)
    off.start(0.0)
    off.state_sent(0.0)
    off.control(0, [0.0], 0.0)
    assert off.advance(0.04) and off.k == 40  # 39 periods old at the end: no watchdog
    lock = stepper(LockstepStepper, control_timeout_steps=1)
    lock.start(0.0)
    for k in range(5):
        lock.control(k * PERIOD_NS, [0.0], 100.0 * k)
    assert lock.k == 5


def test_fault_kinds():
    assert (DivergenceFault.kind, StepTimeoutFault.kind, PlantFault.kind) == (
        'divergence', 'step_timeout', 'fault')
    timed_out = stepper(LockstepStepper, step_timeout=0.5)
    timed_out.start(0.0)
    timed_out.state_sent(0.0)
    with pytest.raises(StepTimeoutFault):
        timed_out.check_timeout(0.6)


def test_the_watchdog_waits_out_a_take_overs_grace():
    """Before watch_from_step a stale control is held, not a fault; from it on, it is."""
    plant_stepper = stepper(RealtimeStepper, steps=100, control_timeout_steps=3,
                            watch_from_step=20)
    plant_stepper.start(0.0)
    plant_stepper.state_sent(0.0)
    plant_stepper.control(0, [1.0], 0.0)  # u_0 starts the clock; no control after it
    for tick in range(1, 21):  # steps 0-19: u_0, up to 19 periods old, held
        assert plant_stepper.advance(tick * 0.001 + 1e-5)
    with pytest.raises(StaleControlFault, match=r'step 20 .* 20 periods old > '
                       'control_timeout_steps = 3'):
        plant_stepper.advance(0.021 + 1e-5)
