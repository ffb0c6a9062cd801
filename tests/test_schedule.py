"""The reference node's burst-ahead schedule (cndsc_reference.schedule), no ROS."""


import numpy as np
import pytest

from cndsc_core.builders import build_controller, build_plant
from cndsc_core.reference import Sine
from cndsc_core.simulate import simulate_sampled
from cndsc_core.timebase import seconds
from cndsc_reference.schedule import ReferenceSchedule, ScheduleFault

PERIOD_NS = 1_000_000  # 1 kHz
DT = seconds(PERIOD_NS)


def schedule(period, steps=100, lockstep=True, signal=None):
    return ReferenceSchedule(signal or Sine(), PERIOD_NS, steps, period, lockstep)


def burst_steps(reference_schedule, clock_k):
    """Steps published on the /clock of step ``clock_k``."""
    burst = reference_schedule.on_clock(clock_k * PERIOD_NS)
    return [ns // PERIOD_NS for ns, _, _ in burst]


@pytest.mark.parametrize('period, clocks, bursts', [
    (1, [0, 1, 2, 3], [[0, 1, 2], [3], [4], [5]]),
    (2, [0, 2, 4], [[0, 1, 2, 3, 4], [5, 6], [7, 8]]),
    (10, [0, 10, 20], [list(range(21)), list(range(21, 31)), list(range(31, 41))]),
])
def test_each_clock_publishes_what_is_new_through_two_periods_ahead(period, clocks, bursts):
    reference_schedule = schedule(period)
    assert [burst_steps(reference_schedule, c) for c in clocks] == bursts


def test_bursts_stop_at_n_and_publish_every_step_once():
    reference_schedule = schedule(10, steps=25)
    bursts = [burst_steps(reference_schedule, c) for c in (0, 10, 20)]
    assert bursts == [list(range(21)), list(range(21, 26)), []]
    assert reference_schedule.next_k == 26


def test_a_thinned_clock_keeps_two_periods_published_ahead():
    # P = 7 does not divide N = 100: at every /clock of step c everything through
    # min(c + 14, N) is out, each step exactly once.
    reference_schedule = schedule(7, steps=100)
    published = []
    for c in range(0, 101, 7):
        published += burst_steps(reference_schedule, c)
        assert published[-1] == min(c + 14, 100)
    assert published == list(range(101))


def test_values_are_the_in_process_loops_bit_for_bit():
    steps = 40
    reference_schedule = schedule(3, steps=steps)
    samples = []
    for c in range(0, steps + 1, 3):
        samples += reference_schedule.on_clock(c * PERIOD_NS)
    plant = build_plant(1)
    loop = simulate_sampled(plant, build_controller('dsc_pe', plant), Sine(), steps * DT, DT)
    stamps, y_r, dy_r = (np.array(column) for column in zip(*samples))
    assert np.array_equal(stamps, np.arange(steps + 1) * PERIOD_NS)
    assert np.array_equal(y_r, loop.y_r) and np.array_equal(dy_r, loop.dy_r)


def test_t_k_is_k_times_dt_not_the_stamp_in_seconds():
    # With the signal t -> (t, 0), y_r is the time it was evaluated at.
    reference_schedule = schedule(1, steps=30, signal=lambda t: (t, 0.0))
    samples = []
    for c in range(31):
        samples += reference_schedule.on_clock(c * PERIOD_NS)
    times = [t for _, t, _ in samples]
    assert times == [k * DT for k in range(31)]
    assert times != [seconds(ns) for ns, _, _ in samples]  # they differ at k = 11, 15, ...


def test_a_clock_off_the_grid_is_a_fault():
    with pytest.raises(ScheduleFault) as fault:
        schedule(1).on_clock(1_500_000)
    assert str(fault.value) == ('/clock 1500000 ns is not a multiple of the period 1000000 ns '
                                '(rate mismatch between plant and reference)')


def test_a_lockstep_clock_gap_larger_than_p_is_a_fault():
    reference_schedule = schedule(1)
    burst_steps(reference_schedule, 0)
    with pytest.raises(ScheduleFault) as fault:
        reference_schedule.on_clock(5 * PERIOD_NS)
    assert str(fault.value) == ('/clock of step 5 follows step 0: more than '
                                'clock_period_steps = 1 apart; give plant and reference the '
                                'same clock_period_steps')
    assert reference_schedule.next_k == 3  # nothing published by the faulty /clock


def test_a_gap_of_p_is_fine_and_in_real_time_any_gap_is():
    lockstep = schedule(5)
    assert burst_steps(lockstep, 0) == list(range(11))
    assert burst_steps(lockstep, 5) == list(range(11, 16))
    with pytest.raises(ScheduleFault, match='step 11 follows step 5'):
        burst_steps(lockstep, 11)
    realtime = schedule(5, lockstep=False)
    burst_steps(realtime, 0)
    assert burst_steps(realtime, 17) == list(range(11, 28))  # the plant skipped a /clock


def test_a_repeated_clock_publishes_nothing_again():
    reference_schedule = schedule(2)
    assert burst_steps(reference_schedule, 0) == [0, 1, 2, 3, 4]
    assert burst_steps(reference_schedule, 0) == []
