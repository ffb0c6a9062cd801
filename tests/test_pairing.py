"""The controller's pairing of states and references (cndsc_controller.pairing), no ROS."""


import pytest

from cndsc_controller.pairing import PairingFault, Sample, StepPairing
from cndsc_core.timebase import seconds

PERIOD_NS = 1_000_000  # 1 kHz


def lockstep(order=2, step_timeout=5.0):
    return StepPairing(PERIOD_NS, order, step_timeout)


def realtime(order=2, step_timeout=5.0):
    return StepPairing(PERIOD_NS, order, step_timeout, realtime=True)


def step_ns(k):
    return k * PERIOD_NS


@pytest.mark.parametrize('state_first', [True, False])
def test_a_step_pairs_when_its_second_half_arrives(state_first):
    pairing = lockstep()
    halves = [lambda: pairing.add_state(step_ns(0), [0.25, -1.5], wall=1.0),
              lambda: pairing.add_reference(step_ns(0), [0.75], [2.0], wall=1.1)]
    if not state_first:
        halves.reverse()
    assert halves[0]() is None
    pair = halves[1]()
    assert pair.ns == 0 and pair.skipped == 0 and pair.held is None
    assert pair.sample == Sample(0.0, [0.25, -1.5], 0.75, 2.0)
    assert pairing.states == {} and pairing.references == {}


def test_references_ahead_wait_for_their_states():
    # The reference node bursts ahead: y_r of steps 0..4 before x(t_0); each state then
    # completes its own step, in order, and the later references stay pending.
    pairing = lockstep()
    for k in range(5):
        assert pairing.add_reference(step_ns(k), [0.1 * k], [k], wall=0.0) is None
    answered = []
    for k in range(3):
        pair = pairing.add_state(step_ns(k), [k, -k], wall=0.01)
        answered.append((pair.ns, pair.sample.y_r, pair.held and pair.held.x))
    assert answered == [(0, 0.0, None), (step_ns(1), 0.1, [0, 0]), (step_ns(2), 0.2, [1, -1])]
    assert sorted(pairing.references) == [step_ns(3), step_ns(4)]
    assert pairing.last_ns == step_ns(2)


def test_a_state_of_the_wrong_length_is_a_fault():
    with pytest.raises(PairingFault) as fault:
        lockstep(order=3).add_state(0, [1.0, 2.0], wall=0.0)
    assert str(fault.value) == '/plant/state has 2 values, the controller is for n = 3'


@pytest.mark.parametrize('position, velocity', [([], [0.0]), ([1.0, 2.0], [0.0]),
                                                ([1.0], [])])
def test_a_reference_without_one_position_and_one_velocity_is_a_fault(position, velocity):
    with pytest.raises(PairingFault) as fault:
        lockstep().add_reference(0, position, velocity, wall=0.0)
    assert str(fault.value) == '/reference must carry position [y_r] and velocity [dy_r/dt]'


def answer(pairing, k_or_ns, wall=0.0, ns=None):
    ns = step_ns(k_or_ns) if ns is None else ns
    pairing.add_reference(ns, [0.0], [0.0], wall)
    return pairing.add_state(ns, [0.0, 0.0], wall)


def test_lockstep_stamp_off_the_grid_is_a_fault():
    pairing = lockstep()
    with pytest.raises(PairingFault) as fault:
        answer(pairing, None, ns=1_500_000)
    assert str(fault.value) == ('step stamped 0.001500000 s does not follow 0.000000000 s by '
                                'one period (0.001 s)')


def test_lockstep_skipped_step_is_a_fault():
    pairing = lockstep()
    answer(pairing, 0)
    answer(pairing, 1)
    with pytest.raises(PairingFault) as fault:
        answer(pairing, 3)
    assert str(fault.value) == ('step stamped 0.003000000 s does not follow 0.001000000 s by '
                                'one period (0.001 s)')
    assert pairing.last_ns == step_ns(1)  # the faulty step was not taken


def test_realtime_answer_drops_older_halves_and_counts_the_skipped_steps():
    pairing = realtime()
    first = answer(pairing, 0)
    for k in range(2, 7):  # references ahead, but that of step 1 is late
        pairing.add_reference(step_ns(k), [0.5 * k], [0.0], wall=0.0)
    assert pairing.add_state(step_ns(1), [1.0, 1.0], wall=0.0) is None
    # The plant skips step 2; x(t_3) completes step 3.
    pair = pairing.add_state(step_ns(3), [3.0, 3.0], wall=0.0)
    assert pair.ns == step_ns(3) and pair.sample.y_r == 1.5
    assert pair.skipped == 2 and pair.held == first.sample
    # The state of step 1 and the reference of 2 are moot; 4..6 wait for their states.
    assert pairing.states == {}
    assert sorted(pairing.references) == [step_ns(4), step_ns(5), step_ns(6)]
    assert pairing.skipped_steps == 2


def test_realtime_skipped_counts_add_up_and_are_zero_for_consecutive_steps():
    pairing = realtime()
    skipped = [answer(pairing, k).skipped for k in (0, 1, 2, 6, 7, 10)]
    assert skipped == [0, 0, 0, 3, 0, 2]
    assert pairing.skipped_steps == 5
    assert pairing.last_sample.t == seconds(step_ns(10))


def test_realtime_does_not_check_the_grid():
    pairing = realtime()
    answer(pairing, 0)
    pair = answer(pairing, None, ns=2_500_000)  # one whole period between: 1 skipped
    assert pair.ns == 2_500_000 and pair.skipped == 1


def test_timeout_names_the_missing_partner_with_a_fake_clock():
    pairing = lockstep(step_timeout=0.5)
    answer(pairing, 0, wall=10.0)  # answered: never overdue
    pairing.add_state(step_ns(1), [0.0, 0.0], wall=10.0)
    pairing.add_reference(step_ns(2), [0.0], [0.0], wall=10.2)
    assert pairing.overdue(10.5) is None  # exactly step_timeout is not too long
    assert pairing.overdue(10.6) == ('/reference', step_ns(1))
    with pytest.raises(PairingFault) as fault:
        pairing.check_timeout(10.6)
    assert str(fault.value) == 'no /reference for t = 0.001000 s within step_timeout = 0.5 s'
    pairing.add_reference(step_ns(1), [0.0], [0.0], wall=10.6)  # step 1 answered
    assert pairing.overdue(10.65) is None
    assert pairing.overdue(10.75) == ('/plant/state', step_ns(2))
    pairing.check_timeout(10.65)  # nothing overdue yet: no fault


def test_realtime_newest_answers_a_queued_burst_once_and_skips_the_rest():
    # 50 states and references queued while the controller computed: only the newest
    # complete step is answered, the 49 before it are skipped (held), later references wait.
    pairing = realtime()
    first = pairing.add_reference(0, [0.0], [0.0], wall=0.0, pair=False)
    assert first is None and pairing.add_state(0, [0.0, 0.0], wall=0.0, pair=False) is None
    assert pairing.newest().ns == 0
    for k in range(1, 51):
        pairing.add_reference(step_ns(k), [0.01 * k], [0.0], wall=0.1, pair=False)
        pairing.add_state(step_ns(k), [k, -k], wall=0.1, pair=False)
    for k in range(51, 61):
        pairing.add_reference(step_ns(k), [0.01 * k], [0.0], wall=0.1, pair=False)
    pair = pairing.newest()
    assert pair.ns == step_ns(50) and pair.skipped == 49
    assert pair.sample == Sample(seconds(step_ns(50)), [50, -50], 0.5, 0.0)
    assert pair.held == Sample(0.0, [0.0, 0.0], 0.0, 0.0)
    assert pairing.newest() is None  # nothing complete is left
    assert pairing.states == {} and sorted(pairing.references) == [step_ns(k)
                                                                   for k in range(51, 61)]
    assert (pairing.answered_steps, pairing.skipped_steps, pairing.last_step) == (2, 49, 50)
    assert pairing.answered_steps + pairing.skipped_steps == pairing.last_step + 1


def test_realtime_a_half_older_than_the_last_answer_is_dropped_on_arrival():
    pairing = realtime()
    answer(pairing, 0)
    answer(pairing, 3)
    assert pairing.add_state(step_ns(2), [2.0, 2.0], wall=0.0) is None
    assert pairing.add_reference(step_ns(3), [0.0], [0.0], wall=0.0) is None
    assert pairing.states == {} and pairing.references == {}
    assert pairing.overdue(1e9) is None  # a dropped half never times out


def test_lockstep_answered_and_skipped_add_up_to_the_last_step():
    pairing = lockstep()
    for k in range(4):
        answer(pairing, k)
    assert (pairing.answered_steps, pairing.skipped_steps, pairing.last_step) == (4, 0, 3)
