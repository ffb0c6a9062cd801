"""The replay player's logic, ROS-free: a recording as sim steps, and the state machine that
plays them (paused or playing, rate, position, loop), driven by ``replay.py``'s node shell.

A **step** is every replayed message of one sim time: the messages whose header stamp is
t_k, on every topic, in bag order. A message whose type has no stamp joins the step of the
stamped message before it in bag order (the first step, if it comes before any); in a bag
with no stamped message at all each message is a step of its own. Steps play in stamp
order, each at its first message's bag time scaled by the rate: at ``anchor_wall +
(bag_ns − anchor_bag_ns) / rate``, re-anchored whenever the playback resumes, seeks, changes
rate or starts a new pass. A step goes out whole, so a pause, a seek or a rate change takes
effect between two steps.

Times: ``seek`` and ``--until`` are sim time (header stamps, s); ``--start-offset`` is bag
time (s from the first replayed message), as in ``ros2 bag play``. Wall times are the
caller's (``time.monotonic()``), handed in as ``now`` [s], so the tests drive a fake clock.
"""

import bisect
import math
import re
from collections.abc import Iterable, Sequence
from typing import Any, NamedTuple

from cndsc_core.timebase import NS_PER_S, seconds

__all__ = ['Record', 'Step', 'Answer', 'RemapError', 'group_steps', 'trim_steps',
           'parse_remaps', 'Player']


class Record(NamedTuple):
    """One message to replay.

    Attributes
    ----------
    bag_ns : int
        Bag time (receive time) [ns].
    topic : str
        The recorded topic.
    data : Any
        The payload (CDR bytes), handed to the publisher as it is.
    stamp_ns : int or None
        Its header stamp [ns] (a Clock's ``clock``); None for a type without one.
    """

    bag_ns: int
    topic: str
    data: Any
    stamp_ns: int | None


class Step(NamedTuple):
    """The messages of one sim step.

    Attributes
    ----------
    stamp_ns : int or None
        The step's header stamp [ns] (None in a bag without stamps).
    bag_ns : int
        Bag time [ns] of its first message (its place in the playback's pacing).
    messages : tuple of (str, Any)
        ``(topic, payload)`` in bag order.
    """

    stamp_ns: int | None
    bag_ns: int
    messages: tuple[tuple[str, Any], ...]

    def describe(self, index: int, count: int) -> str:
        """'step 12/201 (t = 0.012000 s, 6 messages)': the step at ``index`` of ``count``."""
        when = '' if self.stamp_ns is None else f't = {seconds(self.stamp_ns):.6f} s, '
        return f'step {index}/{count} ({when}{len(self.messages)} messages)'


class Answer(NamedTuple):
    """A service's answer: ``success`` and a one-line ``message`` (the reason of a refusal)."""

    success: bool
    message: str


class RemapError(ValueError):
    """A ``--remap`` entry that is malformed or names no replayed topic."""


def group_steps(records: Iterable[Record]) -> list[Step]:
    """The sim steps of ``records`` (bag order), in stamp order; see the module docstring.

    Parameters
    ----------
    records : iterable of Record
        The messages in bag-time order.

    Returns
    -------
    list of Step
    """
    ordered = list(records)
    stamps = [r.stamp_ns for r in ordered if r.stamp_ns is not None]
    if not stamps:
        return [Step(None, r.bag_ns, ((r.topic, r.data),)) for r in ordered]
    groups: dict[int, list[Record]] = {}
    current = stamps[0]  # messages before the first stamped one join its step
    for record in ordered:
        if record.stamp_ns is not None:
            current = record.stamp_ns
        groups.setdefault(current, []).append(record)
    return [Step(stamp, min(r.bag_ns for r in group), tuple((r.topic, r.data) for r in group))
            for stamp, group in sorted(groups.items())]


def trim_steps(steps: Sequence[Step], start_offset_s: float = 0.0,
               until_s: float | None = None) -> list[Step]:
    """The steps a replay plays: from the first whose bag time is ``start_offset_s`` [s] or
    more after the first message's, up to the last stamped ``until_s`` [s] or earlier.

    Raises
    ------
    ValueError
        Nothing left, with a line naming the option (``--start-offset`` past the end,
        ``--until`` before the first step played or in a bag without stamps).
    """
    if not steps:
        raise ValueError('no messages to replay')
    first = min(step.bag_ns for step in steps)
    last = max(step.bag_ns for step in steps)
    begin = first + round(start_offset_s * NS_PER_S)
    kept = [step for step in steps if step.bag_ns >= begin]
    if not kept:
        raise ValueError(f'--start-offset {start_offset_s} s is past the end of the bag '
                         f'({seconds(last - first):.3f} s long)')
    if until_s is None:
        return kept
    if kept[0].stamp_ns is None:
        raise ValueError(f'--until {until_s} s: the replayed messages have no header stamps '
                         '(--until is in sim time)')
    until_ns = round(until_s * NS_PER_S)
    first_played = kept[0].stamp_ns
    kept = [step for step in kept if step.stamp_ns is not None and step.stamp_ns <= until_ns]
    if not kept:
        raise ValueError(f'--until {until_s} s is before the first step played '
                         f'(t = {seconds(first_played):.6f} s)')
    return kept


#: A topic name as ``--remap`` takes it: ROS name tokens, absolute or relative to '/'.
_TOPIC = re.compile(r'/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*')


def parse_remaps(entries: Iterable[str], published: Iterable[str]) -> dict[str, str]:
    """``FROM:=TO`` entries as ``{FROM: TO}`` (names made absolute).

    Parameters
    ----------
    entries : iterable of str
        The ``--remap`` values.
    published : iterable of str
        The topics the replay publishes (FROM must be one of them).

    Raises
    ------
    RemapError
        A malformed entry or name, a FROM that is not published or given twice, or two
        topics that would be published on the same name.
    """
    published = sorted(published)
    remaps: dict[str, str] = {}
    for entry in entries:
        source, sep, target = entry.partition(':=')
        if not sep or not _TOPIC.fullmatch(source) or not _TOPIC.fullmatch(target):
            raise RemapError(f'--remap {entry}: expected FROM:=TO with two topic names '
                             '(e.g. /plant/state:=/replayed/state)')
        source, target = ('/' + name.lstrip('/') for name in (source, target))
        if source not in published:
            raise RemapError(f'--remap {entry}: no topic {source} is replayed (the replay '
                             f'publishes {", ".join(published) or "nothing"})')
        if source in remaps:
            raise RemapError(f'--remap {entry}: {source} is remapped twice')
        remaps[source] = target
    names: dict[str, str] = {}
    for topic in published:
        name = remaps.get(topic, topic)
        if name in names:
            raise RemapError(f'--remap: {names[name]} and {topic} would both be published on '
                             f'{name}')
        names[name] = topic
    return remaps


class Player:
    """Which step plays when: the replay's state machine (see the module docstring).

    Parameters
    ----------
    steps : sequence of Step
        The steps to play, in order (at least one).
    rate : float
        Playback speed factor over bag time (> 0, finite).
    paused : bool
        Start paused (``--start-paused``).
    loop : bool
        After the last step, start over at the first (``--loop``).

    Attributes
    ----------
    position : int
        Index of the next step to play.
    passes : int
        Completed passes over the steps (``--loop``).
    finished : bool
        The last step was played and there is no loop.
    """

    def __init__(self, steps: Sequence[Step], rate: float = 1.0, paused: bool = False,
                 loop: bool = False):
        if not steps:
            raise ValueError('a player needs at least one step')
        self.steps = list(steps)
        stamps = [step.stamp_ns for step in self.steps]
        #: The steps' stamps [ns], None in a bag without stamps.
        self.stamps: list[int] | None = (None if None in stamps
                                         else [s for s in stamps if s is not None])
        self.rate = rate
        self.paused = paused
        self.loop = loop
        self.position = 0
        self.passes = 0
        self.finished = False
        self._anchor_wall = 0.0
        self._anchor_bag = self.steps[0].bag_ns

    # -- pacing --------------------------------------------------------------------------

    def _anchor(self, now: float) -> None:
        """The next step is due at ``now``; later ones at their bag-time distance / rate."""
        self._anchor_wall = now
        self._anchor_bag = self.steps[self.position].bag_ns

    def start(self, now: float) -> None:
        """Playback begins at wall time ``now`` [s] (paused or not)."""
        self._anchor(now)

    def due_at(self, index: int) -> float:
        """Wall time [s] at which step ``index`` is due while playing."""
        return self._anchor_wall + seconds(self.steps[index].bag_ns - self._anchor_bag) \
            / self.rate

    def wait(self, now: float) -> float | None:
        """Seconds until the next step is due (0 if it is); None while paused or finished."""
        if self.paused or self.finished:
            return None
        return max(0.0, self.due_at(self.position) - now)

    def lag(self, now: float) -> float:
        """How late [s] the next step is at ``now`` (0 if it is not due yet, or while paused
        or finished)."""
        if self.paused or self.finished:
            return 0.0
        return max(0.0, now - self.due_at(self.position))

    def next_due(self, now: float) -> tuple[int, Step] | None:
        """The next step and its index if it is due at ``now`` while playing (the position
        moves past it), else None."""
        if self.paused or self.finished or self.due_at(self.position) > now:
            return None
        return self._advance(now)

    def _advance(self, now: float) -> tuple[int, Step]:
        index = self.position
        self.position += 1
        if self.position == len(self.steps):
            if self.loop:
                self.position = 0
                self.passes += 1
                self._anchor(now)
            else:
                self.position = index  # stays on the last step, which was played
                self.finished = True
        return index, self.steps[index]

    def _at(self) -> str:
        return self.describe(self.position)

    def describe(self, index: int) -> str:
        """The step at ``index`` in a line (:meth:`Step.describe`)."""
        return self.steps[index].describe(index, len(self.steps))

    # -- the services ----------------------------------------------------------------------

    def pause(self) -> Answer:
        """Stop before the next step (paused already: nothing changes)."""
        if self.paused:
            return Answer(True, f'already paused; next: {self._at()}')
        self.paused = True
        return Answer(True, f'paused; next: {self._at()}')

    def resume(self, now: float) -> Answer:
        """Play on from the next step, which is due at once."""
        if not self.paused:
            return Answer(True, f'already playing; next: {self._at()}')
        self.paused = False
        self._anchor(now)
        return Answer(True, f'playing from {self._at()}')

    def toggle_paused(self, now: float) -> Answer:
        """Pause if playing, resume if paused."""
        return self.resume(now) if self.paused else self.pause()

    def play_next(self, now: float) -> tuple[Answer, Step | None]:
        """While paused: the next whole step, to publish now (the position moves past it).
        Refused while playing."""
        if not self.paused:
            return Answer(False, 'play_next works while paused; pause first'), None
        index, step = self._advance(now)
        return Answer(True, f'played {self.describe(index)}'), step

    def seek(self, time_s: float, now: float) -> tuple[Answer, Step | None]:
        """Move to the first step stamped ``time_s`` [s] (sim time) or later; paused or
        playing stays so. Returns the step sought (its stamp is the new /clock), or None
        with the reason of a refusal: no stamps, a time that is not finite or outside the
        steps' stamps; the position then stays."""
        if self.stamps is None:
            return Answer(False, 'the replayed messages have no header stamps (seek is in '
                                 'sim time)'), None
        if not math.isfinite(time_s):
            return Answer(False, f'time must be a finite sim time in s (got {time_s})'), None
        target = round(time_s * NS_PER_S)
        first, last = self.stamps[0], self.stamps[-1]
        if not first <= target <= last:
            return Answer(False, f'time {time_s} s is outside the replayed steps '
                                 f'({seconds(first):.6f} s to {seconds(last):.6f} s)'), None
        self.position = bisect.bisect_left(self.stamps, target)
        self._anchor(now)
        return Answer(True, f'next: {self._at()}'), self.steps[self.position]

    def set_rate(self, rate: float, now: float) -> Answer:
        """Play at ``rate`` times the recorded speed from now on (the playback's bag time
        goes on from where it is); refused unless finite and > 0."""
        if not (math.isfinite(rate) and rate > 0):
            return Answer(False, f'rate must be finite and > 0 (got {rate})')
        if not self.paused and not self.finished:
            # the bag time reached now stays where it is; from here it runs at the new rate
            reached = self._anchor_bag + round((now - self._anchor_wall) * self.rate * NS_PER_S)
            self._anchor_wall, self._anchor_bag = now, reached
        self.rate = rate
        return Answer(True, f'rate {rate:g}')
