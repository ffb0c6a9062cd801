"""The replay player's logic without ROS: sim steps, trimming, remaps and the state machine,
on a fake wall clock."""

import math

import pytest

from cndsc_runtime.player import (
    Player,
    Record,
    RemapError,
    Step,
    group_steps,
    parse_remaps,
    trim_steps,
)

MS = 1_000_000  # ns


def steps_of(count, period_ms=10, bag_period_ms=10, topics=('/a', '/b')):
    """``count`` steps stamped k · period, each with one message per topic, bag time
    k · bag period (+1 µs per topic)."""
    records = [Record(k * bag_period_ms * MS + j * 1000, topic, f'{topic}{k}',
                      k * period_ms * MS)
               for k in range(count) for j, topic in enumerate(topics)]
    return group_steps(records)


# -- steps ---------------------------------------------------------------------------------

def test_a_step_holds_every_topic_of_one_stamp_in_bag_order():
    # a real-time bag: /b of step 0 comes after /a of step 1
    records = [Record(0, '/a', 'a0', 0), Record(5, '/a', 'a1', 10), Record(6, '/b', 'b0', 0),
               Record(9, '/b', 'b1', 10)]
    steps = group_steps(records)
    assert steps == [Step(0, 0, (('/a', 'a0'), ('/b', 'b0'))),
                     Step(10, 5, (('/a', 'a1'), ('/b', 'b1')))]


def test_unstamped_messages_join_the_step_before_them():
    records = [Record(0, '/log', 'l0', None), Record(1, '/a', 'a0', 0),
               Record(2, '/log', 'l1', None), Record(3, '/a', 'a1', 10)]
    steps = group_steps(records)
    assert [s.messages for s in steps] == [(('/log', 'l0'), ('/a', 'a0'), ('/log', 'l1')),
                                           (('/a', 'a1'),)]


def test_a_bag_without_stamps_plays_one_message_per_step():
    steps = group_steps([Record(k, '/chatter', k, None) for k in range(3)])
    assert [(s.stamp_ns, s.messages) for s in steps] == [(None, (('/chatter', k),))
                                                         for k in range(3)]
    with pytest.raises(ValueError, match='--until 1.0 s: the replayed messages have no'):
        trim_steps(steps, until_s=1.0)
    answer, step = Player(steps, paused=True).seek(0.0, 0.0)
    assert not answer.success and 'no header stamps' in answer.message and step is None


def test_trim_by_bag_time_offset_and_sim_time_until():
    # bag time runs 5x faster than sim time (a lockstep bag)
    steps = steps_of(101, period_ms=10, bag_period_ms=2)
    kept = trim_steps(steps, start_offset_s=0.1, until_s=0.8)
    assert [s.stamp_ns for s in kept] == [k * 10 * MS for k in range(50, 81)]
    assert trim_steps(steps, until_s=0.8049)[-1].stamp_ns == 80 * 10 * MS
    with pytest.raises(ValueError, match=r'--until 0.2 s is before the first step played '
                                         r'\(t = 0.500000 s\)'):
        trim_steps(steps, start_offset_s=0.1, until_s=0.2)
    with pytest.raises(ValueError, match=r'--start-offset 1.0 s is past the end of the bag '
                                         r'\(0.200 s long\)'):
        trim_steps(steps, start_offset_s=1.0)
    with pytest.raises(ValueError, match='no messages to replay'):
        trim_steps([])


# -- remaps --------------------------------------------------------------------------------

def test_remaps():
    published = ['/plant/state', '/control', '/clock']
    assert parse_remaps(['/plant/state:=/replayed/state', 'control:=u'], published) == {
        '/plant/state': '/replayed/state', '/control': '/u'}
    assert parse_remaps([], published) == {}


@pytest.mark.parametrize('entries,fragment', [
    (['/nope:=/x'], '--remap /nope:=/x: no topic /nope is replayed (the replay publishes '
                    '/clock, /control, /plant/state)'),
    (['/control'], '--remap /control: expected FROM:=TO'),
    (['/control:=/bad name'], '--remap /control:=/bad name: expected FROM:=TO'),
    (['/control:='], 'expected FROM:=TO'),
    (['/control:=/u', '/control:=/v'], '/control is remapped twice'),
    (['/control:=/clock'], '--remap: /clock and /control would both be published on /clock'),
])
def test_bad_remaps(entries, fragment):
    with pytest.raises(RemapError) as error:
        parse_remaps(entries, ['/plant/state', '/control', '/clock'])
    assert fragment in str(error.value)


# -- the state machine ---------------------------------------------------------------------

def drain(player, now):
    """The stamps [ms] of the steps due at ``now``."""
    out = []
    while (due := player.next_due(now)) is not None:
        out.append(due[1].stamp_ns // MS)
    return out


def test_playing_paces_steps_by_bag_time_over_rate():
    player = Player(steps_of(5, period_ms=10, bag_period_ms=10), rate=2.0)
    player.start(100.0)
    assert drain(player, 100.0) == [0]
    assert player.lag(100.0) == 0.0 and player.lag(100.007) == pytest.approx(0.002)
    assert player.wait(100.0) == pytest.approx(0.005)
    assert drain(player, 100.0049) == []
    assert drain(player, 100.005) == [10]
    assert drain(player, 100.5) == [20, 30, 40]
    assert player.finished and player.wait(100.5) is None


def test_paused_plays_nothing_and_play_next_plays_one_whole_step():
    steps = steps_of(3)
    player = Player(steps, paused=True)
    player.start(0.0)
    assert player.wait(0.0) is None and drain(player, 1e6) == []
    assert player.lag(1e6) == 0.0
    answer, step = player.play_next(0.0)
    assert answer.success and step == steps[0]
    assert step.messages == (('/a', '/a0'), ('/b', '/b0'))
    assert answer.message == 'played step 0/3 (t = 0.000000 s, 2 messages)'
    assert player.play_next(0.0)[1] == steps[1]
    assert drain(player, 1e6) == []  # still paused
    answer, step = player.play_next(0.0)
    assert step == steps[2] and player.finished


def test_play_next_is_refused_while_playing():
    player = Player(steps_of(3))
    player.start(0.0)
    answer, step = player.play_next(0.0)
    assert not answer.success and step is None and 'pause first' in answer.message
    assert player.position == 0


def test_pause_resume_toggle():
    player = Player(steps_of(10))
    player.start(0.0)
    assert drain(player, 0.0) == [0]
    answer = player.pause()
    assert answer.success and answer.message == ('paused; next: step 1/10 (t = 0.010000 s, '
                                                 '2 messages)')
    assert player.pause().message.startswith('already paused')
    assert drain(player, 50.0) == []
    assert player.resume(50.0).message.startswith('playing from step 1/10')
    assert player.resume(50.0).message.startswith('already playing')
    assert drain(player, 50.0) == [10]  # due at once after the resume, then paced again
    assert drain(player, 50.0099) == [] and drain(player, 50.01) == [20]
    assert player.toggle_paused(50.01).message.startswith('paused')
    assert player.paused
    assert player.toggle_paused(60.0).message.startswith('playing')
    assert drain(player, 60.0) == [30]


def test_seek_moves_to_the_first_step_at_or_after_the_time():
    steps = steps_of(101)  # 0 .. 1 s
    player = Player(steps, paused=True)
    player.start(0.0)
    answer, step = player.seek(0.5, 0.0)
    assert answer.success and step == steps[50] and player.paused
    assert answer.message == 'next: step 50/101 (t = 0.500000 s, 2 messages)'
    assert player.play_next(0.0)[1].stamp_ns == 500 * MS
    assert player.seek(0.4951, 0.0)[1] == steps[50]  # between two steps: the later one
    assert player.seek(1.0, 0.0)[1] == steps[100]
    assert player.seek(0.0, 0.0)[1] == steps[0]
    player.resume(10.0)
    player.seek(0.9, 20.0)  # playing: the sought step is due at once
    assert drain(player, 20.0) == [900]


@pytest.mark.parametrize('time_s,fragment', [
    (1.5, 'time 1.5 s is outside the replayed steps (0.000000 s to 1.000000 s)'),
    (-0.1, 'time -0.1 s is outside the replayed steps'),
    (math.nan, 'time must be a finite sim time in s (got nan)'),
    (math.inf, 'got inf'),
])
def test_a_seek_outside_is_refused_and_the_player_goes_on(time_s, fragment):
    player = Player(steps_of(101))
    player.start(0.0)
    assert drain(player, 0.05) == [0, 10, 20, 30, 40, 50]
    answer, step = player.seek(time_s, 0.05)
    assert not answer.success and step is None and fragment in answer.message
    assert drain(player, 0.07) == [60, 70]


@pytest.mark.parametrize('rate', [0.0, -1.0, math.nan, math.inf])
def test_a_bad_rate_is_refused(rate):
    player = Player(steps_of(3), rate=2.0)
    answer = player.set_rate(rate, 0.0)
    assert not answer.success and 'rate must be finite and > 0' in answer.message
    assert player.rate == 2.0


def test_set_rate_keeps_the_bag_time_reached():
    player = Player(steps_of(10, period_ms=10, bag_period_ms=10))
    player.start(0.0)
    assert drain(player, 0.004) == [0]
    assert player.set_rate(0.5, 0.004).success  # 4 ms of bag time reached, 6 ms to step 1
    assert drain(player, 0.0159) == [] and drain(player, 0.016) == [10]
    player.pause()
    assert player.set_rate(4.0, 1.0).success and player.rate == 4.0
    player.resume(2.0)
    assert drain(player, 2.0) == [20] and drain(player, 2.0025) == [30]


def test_loop_starts_over():
    player = Player(steps_of(3), loop=True)
    player.start(0.0)
    # the new pass starts at once after the last step, and is paced from there
    assert drain(player, 0.02) == [0, 10, 20, 0]
    assert player.passes == 1 and not player.finished
    assert drain(player, 0.0299) == [] and drain(player, 0.03) == [10]


def test_a_player_needs_steps():
    with pytest.raises(ValueError):
        Player([])
