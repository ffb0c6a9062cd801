"""The node-to-orchestrator protocol: one frozen dataclass per status event, and the
``CNDSC {json}`` line that carries it on a node's stdout.

A line is ``CNDSC `` followed by one JSON object whose key ``event`` is the event's name
(:attr:`Event.name`) and whose other keys are the event's fields; an optional field (one
with a default) that is None is left out. :func:`encode` writes the line, :func:`decode`
reads it back: None for a line that is not a status line, :class:`ProtocolError` for a
status line that is not one of these events (an unknown name, a missing or unknown field,
bad JSON).

A fault (:class:`Fault`) carries its kind, one of :data:`FAULT_KINDS`, from the node to the
orchestrator (summary.json's ``fault.kind``) and on into a campaign's rows.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any, ClassVar

__all__ = ['PREFIX', 'FAULT_KINDS', 'ProtocolError', 'Event', 'Parameters', 'Ready',
           'Started', 'Progress', 'Done', 'Counts', 'Recorded', 'Failed', 'Fault',
           'Scheduling', 'Skeleton', 'Pingpong', 'EVENTS', 'encode', 'decode']

#: What starts every status line.
PREFIX = 'CNDSC '

#: summary.json's ``fault.kind``: those a node reports in its :class:`Fault` before it exits
#: (divergence, stale_control, violation, step_timeout, disk_full, fault: exit 1;
#: bad_parameter: exit 2), and those the supervisor derives when no event came: a node that
#: exited 1 without one
#: (fault), one killed or gone otherwise (node_died), counts that do not add up
#: (count_mismatch), a stop asked by SIGINT / SIGTERM (interrupted).
FAULT_KINDS = ('divergence', 'stale_control', 'violation', 'step_timeout', 'disk_full',
               'bad_parameter', 'fault', 'node_died', 'count_mismatch', 'interrupted')


class ProtocolError(ValueError):
    """A ``CNDSC`` line that is no event of this protocol."""


@dataclass(frozen=True)
class Event:
    """Base of the status events; ``name`` is the wire's ``event`` key."""

    name: ClassVar[str] = ''

    def fields(self) -> dict[str, Any]:
        """The wire fields (all but ``event``); an optional field that is None left out."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if getattr(self, f.name) is not None or f.default is dataclasses.MISSING}

    @classmethod
    def from_fields(cls, fields: dict[str, Any]) -> Event:
        """The event of the wire ``fields``; ProtocolError if one is missing or unknown."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(fields) - known)
        if unknown:
            raise ProtocolError(f"event '{cls.name}': unknown field '{unknown[0]}' "
                                f"(fields: {', '.join(sorted(known))})")
        try:
            return cls(**fields)
        except TypeError:
            required = [f.name for f in dataclasses.fields(cls)
                        if f.default is dataclasses.MISSING
                        and f.default_factory is dataclasses.MISSING]
            missing = [name for name in required if name not in fields]
            raise ProtocolError(f"event '{cls.name}': missing field '{missing[0]}'") from None


@dataclass(frozen=True)
class Parameters(Event):
    """A node's effective parameters (``values``: name → value) and its rmw, reported once
    its parameters are final, before it announces ready."""

    name: ClassVar[str] = 'parameters'
    node: str
    rmw: str
    values: dict[str, Any]


@dataclass(frozen=True)
class Ready(Event):
    """A node of ``role`` has matched every subscription it must reach."""

    name: ClassVar[str] = 'ready'
    role: str


@dataclass(frozen=True)
class Started(Event):
    """The driver started step 0 of ``steps``, at ``rate_hz`` [Hz]."""

    name: ClassVar[str] = 'started'
    steps: int
    rate_hz: float


@dataclass(frozen=True)
class Progress(Event):
    """The driver is at ``step``: simulated time ``sim_time`` [s], ``wall_time`` [s] since
    step 0."""

    name: ClassVar[str] = 'progress'
    step: int
    sim_time: float
    wall_time: float


@dataclass(frozen=True)
class Done(Event):
    """The driver's last step is over, ``wall_time`` [s] after step 0; in real time with
    the run's statistics (``realtime``)."""

    name: ClassVar[str] = 'done'
    steps: int
    wall_time: float
    realtime: dict[str, Any] | None = None


@dataclass(frozen=True)
class Counts(Event):
    """What the node of ``role`` published (topic → messages) or, the recorder, recorded,
    reported on its way out. The recorder adds its ``bag``, the messages it wrote after the
    stop (``drained_at_stop``), after a refused write those ``lost`` and, with a live view,
    what the view sent and dropped (``live``: ``url``, per topic ``sent`` and ``dropped``,
    ``unstamped``, ``viewers``); the controller the steps it held and answered and the
    states that left its RBF center box."""

    name: ClassVar[str] = 'counts'
    role: str
    published: dict[str, int] | None = None
    recorded: dict[str, int] | None = None
    bag: str | None = None
    drained_at_stop: int | None = None
    lost: dict[str, int] | None = None
    live: dict[str, Any] | None = None
    held_steps: int | None = None
    answered_steps: int | None = None
    last_answered_step: int | None = None
    center_box: dict[str, Any] | None = None
    controllers: dict[str, Any] | None = None


@dataclass(frozen=True)
class Recorded(Event):
    """The recorder's counts so far (topic → messages in the bag)."""

    name: ClassVar[str] = 'recorded'
    recorded: dict[str, int]


@dataclass(frozen=True)
class MemberFailed(Event):
    """In a run with several controllers: controller ``node``'s law failed at ``step``; the
    node stays up and answers no more (the fallback may take over)."""

    name: ClassVar[str] = 'member_failed'
    node: str
    step: int
    cause: str


@dataclass(frozen=True)
class Failed(Event):
    """In a process of several nodes: the name of the one that failed."""

    name: ClassVar[str] = 'failed'
    node: str


@dataclass(frozen=True)
class Fault(Event):
    """What ends a node: ``kind`` (one of :data:`FAULT_KINDS`), the ``node``'s name (None
    when it was not built), the one-line ``message`` and, when the fault carries them, the
    run's real-time ``statistics`` so far. A bad parameter (kind 'bad_parameter') names the
    node's ``role`` and the ``parameter``, so that the orchestrator finds the parameter's
    section in the --params files."""

    name: ClassVar[str] = 'fault'
    kind: str
    node: str | None
    message: str
    statistics: dict[str, Any] | None = None
    role: str | None = None
    parameter: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ProtocolError(f"event 'fault': kind '{self.kind}' is none of "
                                f"{', '.join(FAULT_KINDS)}")


@dataclass(frozen=True)
class Scheduling(Event):
    """A process's nodes and its threads as the kernel scheduled them at the stop (each a
    dict: tid, comm, policy, priority, ...)."""

    name: ClassVar[str] = 'scheduling'
    nodes: list[str]
    threads: list[dict[str, Any]]


@dataclass(frozen=True)
class Skeleton(Event):
    """The skeleton benchmark's rate: ``steps`` at ``steps_per_s``."""

    name: ClassVar[str] = 'skeleton'
    steps: int
    steps_per_s: float


@dataclass(frozen=True)
class Pingpong(Event):
    """The ping-pong benchmark's result (its keys are the wire fields: status, round trips
    per second, percentiles, ...; they differ by outcome)."""

    name: ClassVar[str] = 'pingpong'
    result: dict[str, Any]

    def fields(self) -> dict[str, Any]:
        return dict(self.result)

    @classmethod
    def from_fields(cls, fields: dict[str, Any]) -> Event:
        return cls(result=dict(fields))


#: Event class by its wire name.
EVENTS: dict[str, type[Event]] = {cls.name: cls for cls in (
    Parameters, Ready, Started, Progress, Done, Counts, Recorded, MemberFailed, Failed, Fault,
    Scheduling, Skeleton, Pingpong)}


def encode(event: Event) -> str:
    """The status line of ``event`` (no newline)."""
    return PREFIX + json.dumps({'event': event.name, **event.fields()})


def decode(line: str) -> Event | None:
    """The event of a status line; None for a line that is not one (not ``CNDSC ``).

    Raises
    ------
    ProtocolError
        A ``CNDSC`` line whose JSON is bad, or names no known event, or whose fields do not
        fit it.
    """
    if not line.startswith(PREFIX):
        return None
    try:
        fields = json.loads(line[len(PREFIX):])
    except json.JSONDecodeError as error:
        raise ProtocolError(f'status line is not JSON ({error}): {line.strip()[:80]}') from None
    if not isinstance(fields, dict):
        raise ProtocolError(f'status line is not a JSON object: {line.strip()[:80]}')
    name = fields.pop('event', None)
    cls = EVENTS.get(name) if isinstance(name, str) else None
    if cls is None:
        raise ProtocolError(f"status line with unknown event {name!r} (events: "
                            f"{', '.join(EVENTS)})")
    return cls.from_fields(fields)
