"""Several controllers in one run (no ROS): roles, switch schedules, hand-over, fail-over.

A run may host, beside the active controller, *standby* controllers (configured, not fed
until a switch activates them), *shadows* (fed every step on the same measurements, their
commands recorded, never applied) and one *fallback* (fed every step like a shadow; it
takes over the step on which the active one fails). This module holds the rules, shared by
the plant node and the controller nodes of the graph and by the in-process loop
(:func:`cndsc_core.simulate.simulate_sampled`), so both make the same decisions:

* :class:`Selector` (the plant's side): which controller commands step k. Its answer, the
  *token* (``NAME``, or ``OUT>IN`` during a blend), goes with the state of step k
  (header.frame_id of /plant/state and /plant/measured); a switch scheduled at step k lands
  on exactly that step.
* :class:`Slot` (a controller's side): from the token of a step, whether the controller is
  fed, whether its law starts again from its initial state, and where its answer goes
  (/control when it commands, its own ``/shadow/NAME/...`` topics otherwise).
* hand-over (:class:`Transfer`): ``none`` (the incoming controller starts from its initial
  state at the switch), ``warm`` (only a shadow or the fallback, whose filters and weights
  have tracked the plant, can be switched to) or ``blend:T`` (the plant's input stage ramps
  u linearly from the outgoing to the incoming command over T s: u = (1 − w)·u_out +
  w·u_in with w = (k − k_s)/m over the m = T/dt steps from the switch k_s on).
"""

from dataclasses import dataclass, field
from typing import Any

from cndsc_core.checks import ParameterError

__all__ = ['ROLES', 'FED_ROLES', 'Member', 'Roster', 'Transfer', 'Switch', 'Command',
           'Selector', 'Slot', 'Decision', 'parse_switches', 'named_in', 'split_named']

#: A controller's role in a run.
ROLES = ('active', 'standby', 'shadow', 'fallback')
#: Roles fed every step whether they command or not.
FED_ROLES = ('shadow', 'fallback')
#: Separates the outgoing from the incoming controller in a blend's token.
BLEND_SEPARATOR = '>'


@dataclass(frozen=True)
class Member:
    """One controller of a run.

    Attributes
    ----------
    name : str
        Its node's name (also its parameters section and its ``/shadow/NAME`` topics).
    role : str
        One of :data:`ROLES`.
    spec : str
        Its controller spec (what the manager lists; '' when not given).
    """

    name: str
    role: str
    spec: str = ''

    @property
    def fed_always(self) -> bool:
        """Whether it is fed every step (a shadow, the fallback)."""
        return self.role in FED_ROLES

    def parameter(self) -> str:
        """Its entry of the run-level ``controllers`` parameter: ``NAME=ROLE[:SPEC]``."""
        return f'{self.name}={self.role}' + (f':{self.spec}' if self.spec else '')


@dataclass(frozen=True)
class Roster:
    """The controllers of a run: exactly one active, at most one fallback, names unique.

    Attributes
    ----------
    members : tuple of Member
    """

    members: tuple[Member, ...]

    def __post_init__(self) -> None:
        names = [m.name for m in self.members]
        duplicate = next((name for name in names if names.count(name) > 1), None)
        if duplicate is not None:
            raise ParameterError(f'controllers: {duplicate} is named twice (NAME= tells two '
                                 'instances of one kind apart)')
        bad = next((m for m in self.members if m.role not in ROLES), None)
        if bad is not None:
            raise ParameterError(f'controllers: {bad.name} has role {bad.role!r}; roles are '
                                 f'{", ".join(ROLES)}')
        for role, most in (('active', 1), ('fallback', 1)):
            count = sum(m.role == role for m in self.members)
            if count > most or (role == 'active' and count < most):
                most_text = 'exactly' if role == 'active' else 'at most'
                raise ParameterError(f'controllers: a run has {most_text} one {role} '
                                     f'controller (got {count})')

    @classmethod
    def from_parameter(cls, entries: list[str] | tuple[str, ...]) -> 'Roster':
        """From the run-level ``controllers`` parameter (``NAME=ROLE[:SPEC]`` entries)."""
        members = []
        for entry in entries:
            name, sep, rest = entry.partition('=')
            role, _, spec = rest.partition(':')
            if not sep or not name:
                raise ParameterError(f'controllers: {entry!r} is not NAME=ROLE')
            members.append(Member(name, role, spec))
        return cls(tuple(members))

    def parameter(self) -> list[str]:
        """The run-level ``controllers`` parameter."""
        return [m.parameter() for m in self.members]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.members)

    @property
    def active(self) -> str:
        """The name of the controller that commands step 0."""
        return next(m.name for m in self.members if m.role == 'active')

    @property
    def fallback(self) -> str | None:
        return next((m.name for m in self.members if m.role == 'fallback'), None)

    def role(self, name: str) -> str:
        """The role of ``name``; KeyError if it is not in the run."""
        for m in self.members:
            if m.name == name:
                return m.role
        raise KeyError(name)


@dataclass(frozen=True)
class Transfer:
    """The hand-over policy at a switch (see the module docstring).

    Attributes
    ----------
    kind : str
        'none', 'warm' or 'blend'.
    blend_s : float
        T [s] of a blend (0 otherwise).
    """

    kind: str = 'none'
    blend_s: float = 0.0

    KINDS = ('none', 'warm', 'blend')

    @classmethod
    def parse(cls, text: str, name: str = 'transfer') -> 'Transfer':
        """From ``none``, ``warm`` or ``blend:T`` (T > 0 [s]); ParameterError naming ``name``."""
        kind, sep, value = text.partition(':')
        if kind not in cls.KINDS or bool(sep) != (kind == 'blend'):
            raise ParameterError(f'{name}: {text!r} is not none, warm or blend:T (T in s)')
        if kind != 'blend':
            return cls(kind)
        try:
            seconds = float(value)
        except ValueError:
            seconds = float('nan')
        if not seconds > 0.0 or seconds == float('inf'):
            raise ParameterError(f'{name}: {text}: blend:T needs a duration T > 0 s')
        return cls('blend', seconds)

    def text(self) -> str:
        """The form :meth:`parse` reads."""
        return f'blend:{self.blend_s:g}' if self.kind == 'blend' else self.kind

    def blend_steps(self, dt: float) -> int:
        """m, the steps of a blend's ramp (at least 1; 0 without a blend)."""
        return max(round(self.blend_s / dt), 1) if self.kind == 'blend' else 0


@dataclass(frozen=True)
class Switch:
    """A switch to ``to`` landing on step ``step`` (its state is the first ``to`` answers)."""

    step: int
    to: str
    cause: str = 'scheduled'

    def text(self, dt: float) -> str:
        return f'{self.step * dt:.9g}={self.to}'


def parse_switches(entries: list[str] | tuple[str, ...], dt: float, steps: int,
                   roster: Roster, transfer: Transfer, name: str = 'switch'
                   ) -> tuple[Switch, ...]:
    """The schedule ``T=NAME ...`` (T in sim seconds) as switches on the step grid.

    Each T must lie on the grid (k = T/dt whole), within 0 < T ≤ duration, the times strictly
    increasing; NAME a standby or shadow of ``roster`` (the active one is switched to only
    back, the fallback never: it takes over on a failure) and not already in command; with
    ``warm`` a shadow.

    Raises
    ------
    ParameterError
        One line naming ``name`` and the entry.
    """
    switches: list[Switch] = []
    current = roster.active
    for entry in entries:
        text, sep, target = entry.partition('=')
        try:
            t = float(text)
        except ValueError:
            t = float('nan')
        if not sep or not target or t != t:
            raise ParameterError(f'{name}: {entry!r} is not T=NAME (T in s of sim time)')
        k = round(t / dt)
        if abs(k * dt - t) > 1e-9 * max(1.0, abs(t)):
            raise ParameterError(f'{name}: {entry}: {t} s is not on the step grid '
                                 f'(dt = {dt} s)')
        if not 0 < k <= steps:
            raise ParameterError(f'{name}: {entry}: {t} s is outside the run (0, '
                                 f'{steps * dt:g}] s')
        if switches and k <= switches[-1].step:
            raise ParameterError(f'{name}: {entry}: the times must increase')
        if target not in roster.names:
            raise ParameterError(f'{name}: {entry}: no controller named {target!r} in the run '
                                 f'({", ".join(roster.names)})')
        role = roster.role(target)
        if role == 'fallback':
            raise ParameterError(f'{name}: {entry}: {target} is the fallback; it takes over '
                                 'only when the active controller fails')
        if target == current:
            raise ParameterError(f'{name}: {entry}: {target} is already in command then')
        if transfer.kind == 'warm' and role != 'shadow':
            raise ParameterError(f'{name}: {entry}: --transfer warm switches to a shadow '
                                 f'only ({target} is {role}: its law has not tracked the plant)')
        switches.append(Switch(k, target))
        current = target
    return tuple(switches)


def split_named(token: str) -> tuple[str, ...]:
    """The names a step's token addresses: the commanding one first ('' → none)."""
    return tuple(token.split(BLEND_SEPARATOR)) if token else ()


def named_in(name: str, token: str) -> bool:
    return name in split_named(token)


@dataclass(frozen=True)
class Command:
    """Who commands one step.

    Attributes
    ----------
    names : tuple of str
        The commanding controller, or (outgoing, incoming) during a blend.
    weight : float
        w of the incoming one during a blend (u = (1 − w)·u_out + w·u_in); 1.0 otherwise.
    """

    names: tuple[str, ...]
    weight: float = 1.0

    @property
    def token(self) -> str:
        """The step's token (header.frame_id of its state)."""
        return BLEND_SEPARATOR.join(self.names)

    def mix(self, controls: dict[str, float]) -> float:
        """The u applied, from each named controller's u."""
        if len(self.names) == 1:
            return controls[self.names[0]]
        out, incoming = self.names
        return (1.0 - self.weight) * controls[out] + self.weight * controls[incoming]


@dataclass
class Selector:
    """The plant's side: who commands each step, switches and fail-over as they come.

    Parameters
    ----------
    roster : Roster
    switches : tuple of Switch
        The schedule (increasing steps).
    transfer : Transfer
    dt : float
        Step period [s] (a blend's steps).

    Call :meth:`command` once per published step, k increasing.
    """

    roster: Roster
    switches: tuple[Switch, ...] = ()
    transfer: Transfer = field(default_factory=Transfer)
    dt: float = 1e-3
    #: The switches done and the fail-overs: dicts with step, from, to, transfer, cause.
    events: list[dict] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.current = self.roster.active
        self.pending = sorted(self.switches, key=lambda s: s.step)
        self.ramp: tuple[str, str, int, int] | None = None  # out, in, k_s, m
        self.last_k = -1
        self.failed: set[str] = set()

    def command(self, k: int) -> Command:
        """The command of step ``k`` (switches due by ``k`` land here)."""
        self.last_k = k
        while self.pending and self.pending[0].step <= k:
            self._land(self.pending.pop(0), k)
        if self.ramp is not None:
            out, incoming, start, m = self.ramp
            if k < start + m and out not in self.failed:
                return Command((out, incoming), (k - start) / m)
            self.ramp = None
        return Command((self.current,))

    def _land(self, switch: Switch, k: int) -> None:
        if self.ramp is not None:  # a new switch ends the ramp under way
            self.ramp = None
        m = self.transfer.blend_steps(self.dt)
        self.events.append({'step': k, 'time_s': k * self.dt, 'from': self.current,
                            'to': switch.to, 'transfer': self.transfer.text(),
                            'cause': switch.cause})
        if m:
            self.ramp = (self.current, switch.to, k, m)
        self.current = switch.to

    def schedule(self, to: str, at_step: int | None) -> tuple[bool, str, int]:
        """A live switch to ``to`` at ``at_step`` (None: the next step to be published).

        Returns
        -------
        (bool, str, int)
            Accepted, the reason when not, the step it lands on.
        """
        step = self.last_k + 1 if at_step is None or at_step < 0 else at_step
        if to not in self.roster.names:
            return False, f'no controller named {to!r} (known: {", ".join(self.roster.names)})', -1
        role = self.roster.role(to)
        if role == 'fallback':
            return False, f'{to} is the fallback: it takes over only on a failure', -1
        if to in self.failed:
            return False, f'{to} has failed', -1
        if self.transfer.kind == 'warm' and role != 'shadow':
            return False, f'transfer warm switches to a shadow only ({to} is {role})', -1
        if step <= self.last_k:
            return False, f'step {step} is past (step {self.last_k} is published)', -1
        planned = self.pending[-1].to if self.pending else self.current
        if to == planned:
            return False, f'{to} is already in command then', -1
        if self.pending and step <= self.pending[-1].step:
            return False, f'a switch is scheduled at step {self.pending[-1].step} already', -1
        self.pending.append(Switch(step, to, 'requested'))
        return True, '', step

    def fail_over(self, k: int, failed: str, cause: str) -> str | None:
        """``failed`` failed at step ``k``: the fallback commands from ``k`` on; None when
        the run has none (or it is the one that failed)."""
        self.failed.add(failed)
        fallback = self.roster.fallback
        if fallback is None or fallback in self.failed or failed == fallback:
            return None
        self.events.append({'step': k, 'time_s': k * self.dt, 'from': failed,
                            'to': fallback, 'transfer': 'warm', 'cause': cause})
        self.current = fallback
        self.ramp = None
        self.pending = [s for s in self.pending if s.to != failed]
        return fallback


@dataclass(frozen=True)
class Decision:
    """What a controller does with one step.

    Attributes
    ----------
    feed : bool
        Step its law on this sample.
    reset : bool
        First build its law again (initial state), then step it.
    commands : bool
        Its answer goes to /control too (a fed controller's answer always goes to its
        /shadow/NAME topics).
    """

    feed: bool
    reset: bool = False
    commands: bool = False


class Slot:
    """A controller's side: what to do with each step, from the step's token.

    Parameters
    ----------
    name : str
    role : str
        One of :data:`ROLES`.
    transfer : Transfer

    Call :meth:`decide` once per step the controller receives, in order.
    """

    def __init__(self, name: str, role: str, transfer: Transfer) -> None:
        self.name, self.role, self.transfer = name, role, transfer
        self.named_last = False
        self.fed_last = False
        self.stepped = False

    def decide(self, token: str) -> Decision:
        """The decision for a step with ``token``."""
        named = split_named(token)
        if self.name in named:
            activation = not self.named_last
            # A stale law (not fed since) starts again; with 'none' every activation does,
            # but the fallback's take-over is warm by design.
            reset = self.stepped and (not self.fed_last or (
                activation and self.transfer.kind == 'none' and self.role != 'fallback'))
            decision = Decision(True, reset, named[0] == self.name)
        else:
            decision = Decision(self.role in FED_ROLES)
        self.named_last = self.name in named
        self.fed_last = decision.feed
        self.stepped = self.stepped or decision.feed
        return decision


class Bank:
    """The controllers of a run as one controller of the sampled loop (in-process): at each
    step the :class:`Selector` names who commands, each member's :class:`Slot` decides, the
    fed members step, and u is the commanding one's (mixed during a blend). A commanding
    member that fails hands over to the fallback on the same step (without one, its error
    ends the loop); a shadow that fails is fed no more.

    Parameters
    ----------
    roster : Roster
    factories : dict
        name → callable returning a fresh controller keeping the sampled protocol
        (:class:`cndsc_core.controllers.SampledController`).
    switches : tuple of Switch
    transfer : Transfer
    dt : float
        Step period [s].
    steps : int
        N (the records have N + 1 rows).

    Attributes
    ----------
    tokens : list of str
        Per step, the token its state carried ('' on a step whose state the link dropped).
    answers : dict
        name → (list of u per step, NaN where not fed; list of diagnostic value lists, None
        where not fed).
    failures : list of dict
        step, name, cause of every member that failed.
    """

    def __init__(self, roster: Roster, factories: dict, switches: tuple[Switch, ...] = (),
                 transfer: Transfer | None = None, dt: float = 1e-3, steps: int = 0) -> None:
        transfer = transfer or Transfer()
        self.roster, self.factories, self.dt = roster, factories, dt
        self.selector = Selector(roster, switches, transfer, dt)
        self.slots = {m.name: Slot(m.name, m.role, transfer) for m in roster.members}
        self.laws = {name: factories[name]() for name in roster.names}
        self.tokens = [''] * (steps + 1)
        self.answers: dict[str, tuple[list, list]] = {
            name: ([float('nan')] * (steps + 1), [None] * (steps + 1)) for name in roster.names}
        self.failures: list[dict] = []
        self.dead: set[str] = set()
        self.held: tuple | None = None  # a hold the loop asked for, applied per member
        self.diagnostic_names: tuple[str, ...] = ()
        self.max_dt = min(getattr(law, 'max_dt', float('inf')) for law in self.laws.values())

    def hold(self, t: float, x: Any, y_r: float, dy_r: float, steps: int, dt: float) -> None:
        """Samples were dropped since (t, x, y_r, dy_r): each member fed next holds it first
        (unless its law starts again)."""
        self.held = (t, x, y_r, dy_r, steps, dt)

    def step(self, t: float, x: Any, y_r: float, dy_r: float,
             dt: float) -> tuple[float, tuple[float, ...]]:
        """u_k and the commanding member's diagnostics of the sample at t = t_k."""
        k = round(t / dt)
        for skipped in range(self.selector.last_k + 1, k):  # steps whose state was dropped
            self.tokens[skipped] = self.selector.command(skipped).token
        command = self.selector.command(k)
        self.tokens[k] = command.token
        answered: dict[str, tuple] = {}
        errors: dict[str, Exception] = {}
        held, self.held = self.held, None
        for member in self.roster.members:
            name = member.name
            decision = self.slots[name].decide(command.token)
            if not decision.feed or name in self.dead:
                continue
            if decision.reset:
                self.laws[name] = self.factories[name]()
            law = self.laws[name]
            try:
                if held is not None and not decision.reset:
                    law.hold(*held)
                u, values = law.step(t, x, y_r, dy_r, dt)
            except ParameterError:
                raise
            except Exception as failure:  # any failure of a law is recorded
                errors[name] = failure
                continue
            answered[name] = (u, values)
            us, diagnostics = self.answers[name]
            us[k], diagnostics[k] = u, list(values)
        for name, problem in errors.items():
            cause = f'{type(problem).__name__}: {problem}'
            self.failures.append({'step': k, 'name': name, 'cause': cause})
            self.dead.add(name)
            if name in command.names:
                if self.selector.fail_over(k, name, cause) is None or \
                        self.roster.fallback not in answered:
                    raise problem
                command = Command((self.roster.fallback,))
        u = command.mix({name: answered[name][0] for name in command.names})
        return u, ()


#: The notices on /controller/failure (header.frame_id): a controller's own failure,
#: ``NAME: cause``; the plant's hand-over to the fallback, ``NAME>FALLBACK: cause``.
def failure_notice(name: str, cause: str) -> str:
    """A controller's notice that it failed."""
    return f'{name}: {cause}'


def takeover_notice(failed: str, fallback: str, cause: str) -> str:
    """The plant's notice that ``fallback`` commands from the notice's step on."""
    return f'{failed}{BLEND_SEPARATOR}{fallback}: {cause}'


def read_notice(text: str) -> tuple[str, str | None, str]:
    """(failed, the fallback taking over or None, cause) of a /controller/failure notice."""
    who, _, cause = text.partition(': ')
    failed, sep, fallback = who.partition(BLEND_SEPARATOR)
    return failed, (fallback if sep else None), cause


class ControlMixer:
    """The plant's input stage in a run with several controllers: the u of each step from
    the controllers its :class:`Selector` names (mixed during a blend).

    Parameters
    ----------
    selector : Selector
    realtime : bool
        Real time: mix the newest command of each named controller, whatever its step.
    period_ns : int
        dt [ns] (a stamp's step).
    """

    def __init__(self, selector: Selector, realtime: bool, period_ns: int) -> None:
        self.selector = selector
        self.realtime = realtime
        self.period_ns = period_ns
        self.commands: dict[int, Command] = {}  # ns -> command of a published step
        self.received: dict[int, dict[str, float]] = {}  # lockstep: ns -> name -> u
        self.newest: dict[str, tuple[int, float]] = {}  # real time: name -> (ns, u)
        self.ignored = 0  # real time: commands from a controller not named at their step

    def announce(self, ns: int) -> str:
        """The token of the step published at ``ns`` (its command is kept)."""
        command = self.selector.command(ns // self.period_ns)
        self.commands[ns] = command
        return command.token

    def named(self, ns: int) -> tuple[str, ...]:
        """The controllers step ``ns`` waits for."""
        command = self.commands.get(ns)
        return () if command is None else command.names

    def take_over(self, ns: int, failed: str, cause: str) -> str | None:
        """``failed`` failed at step ``ns``: the fallback's name (it commands that step), or
        None when there is none."""
        fallback = self.selector.fail_over(ns // self.period_ns, failed, cause)
        if fallback is not None:
            for stamp in [s for s in self.commands if s >= ns]:
                self.commands[stamp] = Command((fallback,))
        return fallback

    def receive(self, name: str, ns: int, u: float) -> tuple[int, float] | None:
        """A command of ``name`` for the step at ``ns``; (stamp, u to apply) once the step
        has what it needs, else None. In lockstep a command from a controller the step does
        not name raises ValueError (the caller says who sent it)."""
        command = self.commands.get(ns)
        if command is None or name not in command.names:
            if not self.realtime:
                raise ValueError(f'{name} is not commanding the step stamped {ns} ns')
            self.ignored += 1
            return None
        if self.realtime:
            self.newest[name] = (ns, u)
            if not all(n in self.newest for n in command.names):
                return None
            for old in [s for s in self.commands if s < ns - 10 * self.period_ns]:
                del self.commands[old]
            return ns, command.mix({n: self.newest[n][1] for n in command.names})
        have = self.received.setdefault(ns, {})
        have[name] = u
        if not all(n in have for n in command.names):
            return None
        del self.received[ns]
        for old in [s for s in self.commands if s <= ns]:
            del self.commands[old]
        return ns, command.mix(have)


def roster_states(selector: Selector) -> list[tuple[str, str, str, str]]:
    """The manager's list: per controller (name, spec, state, role) now. The role is the one
    it has in the run (the controller in command is 'active', a demoted one 'standby'); the
    state its lifecycle state: 'active' while it is fed (in command, a shadow, the fallback),
    'inactive' while not, 'failed' after its law failed."""
    rows = []
    for member in selector.roster.members:
        if member.name == selector.current:
            role = 'active'
        elif member.role == 'active':
            role = 'standby'
        else:
            role = member.role
        if member.name in selector.failed:
            state = 'failed'
        else:
            fed = role in ('active', *FED_ROLES) or (
                selector.ramp is not None and member.name in selector.ramp[:2])
            state = 'active' if fed else 'inactive'
        rows.append((member.name, member.spec, state, role))
    return rows
