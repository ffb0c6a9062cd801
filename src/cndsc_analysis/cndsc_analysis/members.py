"""A recorded run with several controllers (:mod:`cndsc_core.switching`): who commanded each
step, the switches, and each controller's own view of the run.

In such a run /plant/state's ``header.frame_id`` carries each step's *token*: the name of
the commanding controller, or ``OUT>IN`` during a blend; every controller publishes its own
u and diagnostics on ``/shadow/NAME/control`` and ``/shadow/NAME/diagnostics`` every step it
is fed (:func:`cndsc_core.topics.member_topics`), and /controller/diagnostics is not
published. A run of one controller has empty tokens and no member topics. No rclpy import.
"""

from dataclasses import dataclass

import numpy as np

from cndsc_analysis.bag import Run
from cndsc_core import topics
from cndsc_core.switching import split_named

__all__ = ['Segment', 'member_names', 'tokens', 'segments', 'switch_points', 'member_run',
           'has_members']


@dataclass(frozen=True)
class Segment:
    """Consecutive steps with the same token.

    Attributes
    ----------
    start_s, end_s : float
        Sim time of its first step and of the next segment's first step (the run's last
        sample for the last segment) [s].
    names : tuple of str
        The commanding controller, or (outgoing, incoming) during a blend.
    """

    start_s: float
    end_s: float
    names: tuple[str, ...]

    @property
    def blend(self) -> bool:
        """Whether u was ramped from one controller to another in it."""
        return len(self.names) > 1


def member_names(run: Run) -> list[str]:
    """The controllers with their own recorded u (``/shadow/NAME/control``, at least one
    message), in bag order."""
    prefix = topics.MEMBER_PREFIX + '/'
    names = []
    for topic in run.streams:
        name, _, rest = topic.removeprefix(prefix).partition('/')
        if topic.startswith(prefix) and rest == 'control' and name:
            names.append(name)
    return names


def has_members(run: Run) -> bool:
    """Whether the run had several controllers: its states carry tokens, or it recorded a
    controller's own topics."""
    return bool(member_names(run)) or any(tokens(run)[1])


def tokens(run: Run) -> tuple[np.ndarray, np.ndarray]:
    """(t [s], token) of each /plant/state message ('' in a run of one controller)."""
    state = run.state
    return state.t, state.message_frame_ids


def segments(run: Run) -> list[Segment]:
    """The run's steps grouped by token, in time order (empty in a run of one controller)."""
    t, marks = tokens(run)
    if not len(t) or not any(marks):
        return []
    starts = [0] + [k for k in range(1, len(marks)) if marks[k] != marks[k - 1]]
    ends = starts[1:] + [len(marks) - 1]
    return [Segment(float(t[a]), float(t[b]), split_named(str(marks[a])))
            for a, b in zip(starts, ends, strict=True)]


def switch_points(run: Run) -> list[tuple[float, str]]:
    """(t [s], name) of each step where another controller starts to come in: its token
    names another incoming controller (the last name) than the step before. A blend's end
    is no switch: its incoming controller was already named."""
    out = []
    previous: tuple[str, ...] = ()
    for segment in segments(run):
        if previous and segment.names and segment.names[-1] != previous[-1]:
            out.append((segment.start_s, segment.names[-1]))
        previous = segment.names or previous
    return out


def member_run(run: Run, name: str, own_control: bool = False) -> Run:
    """``run`` as seen by controller ``name``: its own diagnostics as /controller/diagnostics
    (so :func:`cndsc_analysis.metrics.compute_metrics` and the figures treat it as the
    controller of a run of one), and with ``own_control`` its own u as /control.

    Raises
    ------
    KeyError
        If the run recorded no ``/shadow/NAME/control`` of ``name``.
    """
    control, diagnostics = (topic.name for topic in topics.member_topics(name))
    if control not in run.streams:
        raise KeyError(name)
    streams = {key: stream for key, stream in run.streams.items()
               if key != topics.DIAGNOSTICS.name}
    if diagnostics in run.streams:
        streams[topics.DIAGNOSTICS.name] = run.streams[diagnostics]
    if own_control:
        streams[topics.CONTROL.name] = run.streams[control]
    return Run(run.path, streams)
