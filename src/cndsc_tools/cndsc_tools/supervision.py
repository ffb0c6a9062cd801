"""Process supervision: node graphs as child processes on a leased ROS domain.

The one place that starts, watches and stops processes for every tool (experiments,
re-evaluation, benchmarks). No rclpy here. Each child gets the run's own ROS_DOMAIN_ID
and localhost-only discovery, its own session (Ctrl-C reaches only the supervisor) and
SIGTERM should the supervisor die; it reports by ``CNDSC {json}`` lines on stdout
(:func:`cndsc_runtime.handshake.status`), which arrive on one shared event queue.
A run that fails says what ended it in :attr:`ExperimentError.fault` and what was known by
then (the counts reported) in :attr:`ExperimentError.known`. A child's log that can no
longer be written (a full disk) is given up, never the supervisor.
"""

import collections
import contextlib
import ctypes
import fcntl
import os
import queue
import re
import signal
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from types import FrameType
from typing import IO, Any, NoReturn, TextIO, TypeAlias, TypeVar

from cndsc_analysis.recovery import RecoveryError, recover_bag
from cndsc_core import protocol, topics
from cndsc_core.protocol import FAULT_KINDS  # summary.json's fault kinds, re-exported

__all__ = ['STOP_GRACE_S', 'FAULT_KINDS', 'ExperimentError', 'DomainLease', 'ros_environment',
           'Child', 'stop_together', 'stop_all', 'await_recorded', 'published_counts',
           'failure', 'next_event', 'stopped_cleanly', 'salvage_bag', 'Interrupted',
           'interruptible', 'report_progress', 'supervise', 'known_so_far', 'run_graph']

#: Wall time [s] from SIGINT until SIGTERM (then SIGKILL after 2 s more) at a normal stop.
STOP_GRACE_S = 5.0
#: A node's own one-line errors (cndsc_runtime.process.run_node).
#: A node's own one-line errors: its ROS logger's ERROR line (the time stamp is left out of
#: what is reported), or, before rclpy is up, a plain 'ClassNode: bad arguments:' line.
_OWN_ERROR = re.compile(r'^(?:\[ERROR\] \[[\d.]+\] )?(\[?\w+Node\]?: '
                        r'(?:FAULT|bad parameter|bad arguments):.*)$')

#: After a node has died: each other graph node gets HURRIED_STOP_GRACE_S [s] from SIGTERM
#: before SIGKILL, and the recorder, stopped after them, must be gone HURRIED_STOP_LIMIT_S
#: after the stop began (at least HURRIED_RECORDER_GRACE_S of its own). A node killed while
#: it held its Fast DDS shared-memory port lock stalls its peers' sends to it (1 s per send;
#: docs/troubleshooting.md), so survivors may need SIGKILL; a killed recorder's bag is salvaged.
HURRIED_STOP_GRACE_S = 0.8
HURRIED_STOP_LIMIT_S = 1.5
HURRIED_RECORDER_GRACE_S = 0.4
#: After the graph stopped, the recorder has at most this long [s] to report what the nodes
#: last published before it is stopped too (HURRIED_CATCH_UP_S after a node's death).
RECORDER_CATCH_UP_S = 1.0
HURRIED_CATCH_UP_S = 0.3
#: In a node's environment, '1': it stops on the signal names it reads on its stdin, and at
#: once when its stdin closes (cndsc_runtime.process.run_node).
STOP_ON_STDIN_VARIABLE = 'CNDSC_STOP_ON_STDIN'
#: The children's status events, each with the child that sent it, on one queue.
Events: TypeAlias = 'queue.Queue[tuple[Child, protocol.Event]]'
#: What the ``run`` of :func:`run_graph` returns.
Result = TypeVar('Result')


class ExperimentError(RuntimeError):
    """The run could not start or did not complete; ``exit_code`` is the script's.

    Parameters
    ----------
    message : str
        What the user reads (the script prints it after its name).
    exit_code : int
        1 a fault, 2 bad arguments or parameters, 128 + N signal N.
    fault : dict, optional
        What ended a run whose nodes had started: ``message`` (the one fault line, a node's
        own when it printed one), ``node`` (its name, None if no node's), ``kind`` (one of
        :data:`FAULT_KINDS`); a bad parameter's (exit 2) also the node's ``role`` and the
        ``parameter``.
    """

    def __init__(self, message: str, exit_code: int = 1,
                 fault: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.exit_code = exit_code
        self.fault = fault
        #: What the supervisor knew when the run ended (set by :func:`run_graph`):
        #: ``published`` and ``recorded`` (topic → count, those reported), ``live`` (the
        #: recorder's live-view counts), ``scheduling``
        #: (:func:`scheduling_summary`), ``log_errors`` (logs given up).
        self.known: dict[str, Any] = {}


class DomainLease:
    """An exclusive ROS_DOMAIN_ID for this run, held by a lock file until released.

    Two orchestrators (or tests) on one machine never take the same id, so they never
    hear each other. Ids 1..200 are searched from a pid-derived start.
    """

    def __init__(self, domain_id: int | None = None) -> None:
        candidates = [domain_id] if domain_id is not None else [
            1 + (os.getpid() + i) % 200 for i in range(200)]
        for candidate in candidates:
            handle = open(Path(tempfile.gettempdir()) / f'cndsc-domain-{candidate}.lock', 'w')
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                handle.close()
                continue
            self.domain_id, self._handle = candidate, handle
            return
        raise ExperimentError(f'no free ROS_DOMAIN_ID among {candidates[:5]}...: another '
                              'run holds it', 2)

    def release(self) -> None:
        """Give the id back."""
        self._handle.close()

    def __enter__(self) -> 'DomainLease':
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def ros_environment(domain_id: int) -> dict[str, str]:
    """The children's environment: own domain, localhost discovery, unbuffered output."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    env.pop('ROS_LOCALHOST_ONLY', None)
    return env


def _child_setup() -> None:
    """In the child: own session (Ctrl-C reaches only the orchestrator), and SIGTERM if the
    orchestrator itself dies, so no node outlives it."""
    os.setsid()
    libc = ctypes.CDLL('libc.so.6', use_errno=True)
    libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class Child:
    """One node process (or a container of several nodes), its status events and the tail
    of what it printed.

    ``role`` is the role of its node, or a tuple of the roles of a container's nodes
    (:mod:`cndsc_runtime.container`): each node's status events carry its role, and
    ``counts`` holds each role's 'counts' event.
    """

    def __init__(self, name: str, role: str | Iterable[str], command: Sequence[str],
                 env: Mapping[str, str], events: Events, log_dir: Path, external: bool = False,
                 stop_by_stdin: bool = False) -> None:
        self.name = name
        self.roles = (role,) if isinstance(role, str) else tuple(role)
        #: Not a cndsc node: it reports no status events, and SIGINT may end it by default.
        self.external = external
        #: Behind a launch prefix (ssh, ip netns exec): SIGINT and SIGTERM go as lines on its
        #: stdin, which a prefix passes on where it passes no signal (see :meth:`send`).
        self.stop_by_stdin = stop_by_stdin and not external
        if self.stop_by_stdin:
            env = dict(env, **{STOP_ON_STDIN_VARIABLE: '1'})
        self.log_path = log_dir / f'{name}.log'
        self.tail: collections.deque[str] = collections.deque(maxlen=12)
        #: Role -> that node's 'counts' event (what it published or recorded).
        self.counts: dict[str, protocol.Counts] = {}
        #: The process's last "scheduling" status.
        self.scheduling: protocol.Scheduling | None = None
        #: The name of the node that reported a fault or a bad parameter ('failed' event).
        self.failed_node: str | None = None
        #: The first 'fault' event of its nodes (what ended it: kind, node, message).
        self.fault: protocol.Fault | None = None
        #: Why its log was given up ('' while it is written).
        self.log_error = ''
        self._log: IO[str] | None = open(self.log_path, 'w', buffering=1)
        self.process = subprocess.Popen(command, env=env, stdin=subprocess.PIPE
                                        if self.stop_by_stdin else subprocess.DEVNULL,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                        text=True, bufsize=1, preexec_fn=_child_setup)
        self._threads = [threading.Thread(target=self._read, args=(stream, events), daemon=True)
                         for stream in (self.process.stdout, self.process.stderr)]
        for thread in self._threads:
            thread.start()

    def _read(self, stream: IO[str], events: Events) -> None:
        for line in stream:
            self._keep(line)
            try:
                event = protocol.decode(line)
            except protocol.ProtocolError as error:  # said among its last words
                self.tail.append(f'{self.name}: {error}')
                continue
            if event is not None:
                if isinstance(event, protocol.Failed):
                    self.failed_node = event.node
                elif isinstance(event, protocol.Fault) and self.fault is None:
                    self.fault = event
                events.put((self, event))
            elif line.strip():
                self.tail.append(line.rstrip())

    def _keep(self, line: str) -> None:
        """Write ``line`` to the log; a log that cannot be written (ENOSPC, EIO) is given up,
        its reason kept in :attr:`log_error`: the events still arrive, the tail is kept."""
        log = self._log
        if log is None:
            return
        try:
            log.write(line)
        except (OSError, ValueError) as error:  # ValueError: the other stream's closed it
            if self._log is None:
                return
            self._log = None
            self.log_error = f'{self.log_path}: {getattr(error, "strerror", None) or error}'
            with contextlib.suppress(OSError, ValueError):
                log.close()

    def plays(self, role: str) -> bool:
        """Whether one of this process's nodes has ``role``."""
        return role in self.roles

    def took(self, event: protocol.Event) -> None:
        """Keep ``event`` if it is a node's counts (under that node's role) or its process's
        scheduling."""
        if isinstance(event, protocol.Counts):
            # A container's several controllers report under one role: each is kept.
            key, index = event.role, 1
            while key in self.counts:
                index += 1
                key = f'{event.role}#{index}'
            self.counts[key] = event
        elif isinstance(event, protocol.Scheduling):
            self.scheduling = event

    def own_errors(self) -> list[str]:
        """The node's own one-line errors among the last lines it printed."""
        return [found.group(1) for found in map(_OWN_ERROR.match, self.tail) if found]

    def last_words(self) -> str:
        """What the child printed last: its own error line(s) if it printed any (rclpy's
        callback dump around them is left in the log), else the tail of its output."""
        return '\n'.join(self.own_errors() or self.tail) or '(nothing printed)'

    def fault_record(self) -> dict[str, Any]:
        """summary.json's ``fault`` for this child's end: its own 'fault' event's kind and
        node if it sent one, else the kind its exit code says ('fault' for 1, the code of a
        node's own fault; 'node_died' for a signal or any other code); the message is its
        own error line, else the event's text, else the last line it printed. A bad
        parameter's adds the node's ``role`` and the ``parameter``."""
        event = self.fault
        code = self.process.returncode
        own = self.own_errors()
        message = (own[-1] if own else event and event.message
                   or (self.tail[-1] if self.tail else f'{self.name} exited with code {code}'))
        return {'message': message,
                'node': event and event.node or self.failed_node or self.name,
                'kind': event.kind if event else ('fault' if code == 1 else 'node_died'),
                'node_exit_code': code,
                **({'statistics': event.statistics} if event and event.statistics else {}),
                **({'role': event.role, 'parameter': event.parameter}
                   if event and event.parameter else {})}

    def send(self, sig: int) -> None:
        """Signal the node: directly, or behind a prefix as the signal's name on its stdin
        (SIGKILL: its stdin closed, which stops the node at once, and the prefix killed)."""
        if not self.stop_by_stdin:
            self.process.send_signal(sig)
            return
        assert self.process.stdin is not None  # a pipe whenever stop_by_stdin
        with contextlib.suppress(OSError, ValueError):  # it has gone: nothing to tell it
            if sig == signal.SIGKILL:
                self.process.stdin.close()
            else:
                self.process.stdin.write(f'{signal.Signals(sig).name}\n')
                self.process.stdin.flush()
        if sig == signal.SIGKILL:
            self.process.kill()

    def stop(self, grace: float = STOP_GRACE_S) -> int:
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit code."""
        return stop_together([self], grace)[0]

    def _finish(self) -> int:
        code = self.process.wait()
        if self.stop_by_stdin:
            assert self.process.stdin is not None  # a pipe whenever stop_by_stdin
            with contextlib.suppress(OSError, ValueError):
                self.process.stdin.close()
        for thread in self._threads:
            thread.join(2.0)
        log, self._log = self._log, None
        if log is not None:
            try:
                log.close()
            except OSError as error:  # its last buffered line did not fit
                self.log_error = self.log_error or f'{self.log_path}: {error.strerror}'
        return code


def stop_together(children: Sequence[Child], grace: float = STOP_GRACE_S,
                  hurry: bool = False) -> list[int]:
    """Stop several children at once: SIGINT to all, then SIGTERM, then SIGKILL to those
    still running, each after its wait (``grace``, then 2 s); a process's DDS tear-down takes
    a few tenths of a second, so one at a time would add them up. ``hurry`` (a node has
    died): SIGTERM first (a node then goes without waiting for its readers'
    acknowledgements, see cndsc_runtime.process.run_node), SIGKILL after ``grace``. Returns
    the exit codes."""
    if hurry:
        escalation = [(signal.SIGTERM, grace), (signal.SIGKILL, 2.0)]
    else:
        escalation = [(signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)]
    for sig, wait in escalation:
        running = [c for c in children if c.process.poll() is None]
        if not running:
            break
        for child in running:
            child.send(sig)
        deadline = time.monotonic() + wait
        for child in running:
            try:
                child.process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                continue
    return [child._finish() for child in children]


def salvage_bag(children: Sequence[Child], bag_dir: Path) -> str:
    """If the recorder died (or could not write its bag's summary), its bag has no
    metadata.yaml and no MCAP summary: recover the complete messages
    (cndsc_analysis.recovery) and say how much was kept."""
    recorder = next((c for c in children if c.plays('recorder')), None)
    if recorder is None or (recorder.process.returncode in (0, 2) and recorder.fault is None) \
            or not bag_dir.is_dir() \
            or (bag_dir / 'metadata.yaml').exists() or not any(bag_dir.glob('*.mcap')):
        return ''
    try:
        kept = recover_bag(bag_dir)
    except (RecoveryError, OSError) as error:
        return f'\nbag not recoverable: {error}'
    return (f'\nbag recovered: {kept["messages"]} complete messages kept ('
            + ', '.join(f'{t} {n}' for t, n in kept['topics'].items())
            + f'); damaged original: {kept["damaged"]}')


def stop_all(children: Sequence[Child], events: Events, hurry: bool = False) -> list[str]:
    """Stop every child still running: the graph first (together); then, once the recorder
    holds all they say they published (or after RECORDER_CATCH_UP_S), the recorder.
    ``hurry`` (a node has died): SIGTERM, nobody waits for acknowledgements the dead node will
    never send, and whoever is still running after HURRIED_STOP_GRACE_S (the graph) or at
    HURRIED_STOP_LIMIT_S (the recorder) is killed. Returns the names of the nodes that had
    to be killed."""
    started = time.monotonic()
    graph = [c for c in children if not c.plays('recorder')]
    was_running = [c for c in children if c.process.poll() is None]
    stop_together(graph, HURRIED_STOP_GRACE_S if hurry else STOP_GRACE_S, hurry)
    recorder = next((c for c in children if c.plays('recorder')), None)
    if recorder is not None:
        await_recorded(recorder, graph, events,
                        HURRIED_CATCH_UP_S if hurry else RECORDER_CATCH_UP_S)
        left = started + HURRIED_STOP_LIMIT_S - time.monotonic()
        stop_together([recorder], max(HURRIED_RECORDER_GRACE_S, left) if hurry
                      else STOP_GRACE_S, hurry)
    return [c.name for c in was_running if c.process.returncode == -signal.SIGKILL]


def published_counts(children: Iterable[Child]) -> dict[str, int]:
    """Messages per topic the children reported as published (those that reported), summed
    over the nodes that publish it (the controllers of a run with several)."""
    published: dict[str, int] = {}
    for child in children:
        for counts in child.counts.values():
            for topic, count in (counts.published or {}).items():
                published[topic] = published.get(topic, 0) + count
    return published


def await_recorded(recorder: Child, graph: Sequence[Child], events: Events,
                   limit: float = RECORDER_CATCH_UP_S) -> None:
    """After the graph has stopped: wait until the recorder reports at least the counts the
    graph's nodes reported as published (their last messages may still be in flight when
    they exit), at most ``limit`` [s]; at once when no graph process reports counts (the
    nodes are in the recorder's container, or external). Keeps every 'counts' event."""
    deadline = time.monotonic() + limit
    recorded: dict[str, int] = {}
    reporting = [c for c in graph if not c.external]
    while recorder.process.poll() is None:
        published = published_counts(graph)
        if (published or not reporting) and all(recorded.get(t, 0) >= n
                                                for t, n in published.items()):
            return
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return
        try:
            child, event = events.get(timeout=min(remaining, 0.05))
        except queue.Empty:
            continue
        child.took(event)
        if isinstance(event, protocol.Recorded) and child is recorder:
            recorded = event.recorded


def failure(child: Child, children: Sequence[Child], events: Events,
            what: str) -> ExperimentError:
    others = [c for c in children if c is not child]
    killed = stop_all(others, events, hurry=True)
    child.stop(0.5)
    bad_parameter = child.process.returncode == 2
    # A bad parameter is the whole story (one line): nothing ran, whoever had to be killed.
    stuck = (f'\n{", ".join(killed)} did not stop in time after SIGTERM (stuck in DDS, e.g. '
             f'sending to the dead node\'s shared-memory port) and '
             f'{"was" if len(killed) == 1 else "were"} killed'
             if killed and not bad_parameter else '')
    # A container names the node that failed (its 'failed' event), like a node's own process.
    return ExperimentError(f'{child.failed_node or child.name} {what} (exit code '
                           f'{child.process.returncode}); its last words:\n'
                           f'{child.last_words()}{stuck}',
                           2 if bad_parameter else 1, child.fault_record())


def next_event(events: Events, children: Sequence[Child]) -> protocol.Event | None:
    """The next status event, or None after 0.1 s; a child that has exited is a failure.
    A 'counts' event is kept by its child (a node reports it on its way out, also after a
    fault, before its process has gone)."""
    for child in children:
        if child.process.poll() is not None:
            raise failure(child, children, events, 'stopped before the run completed')
    try:
        child, event = events.get(timeout=0.1)
    except queue.Empty:
        return None
    child.took(event)
    return event


def stopped_cleanly(child: Child, code: int, stream: TextIO) -> bool:
    """Whether ``child`` stopped as asked: exit code 0, or SIGALRM, by which a node ends its
    exit-time clean-up when it hangs (cndsc_runtime.process.EXIT_LIMIT_S), after it has released
    everything and reported its counts (then a warning on ``stream``)."""
    if code == -signal.SIGALRM:
        stream.write(f'warning: {child.name}: its exit-time clean-up hung and was cut short '
                     f'(SIGALRM) after it had stopped\n')
    if child.external:
        return code in (0, -signal.SIGINT, 128 + signal.SIGINT, -signal.SIGTERM)
    return code in (0, -signal.SIGALRM)


class Interrupted(Exception):
    """SIGINT or SIGTERM reached the supervisor (see :func:`interruptible`)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """While inside: SIGINT and SIGTERM raise :class:`Interrupted` in the main thread (so
    the run can stop its children in order); the previous handlers come back after."""
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def on_signal(signum: int, _frame: FrameType | None) -> NoReturn:
        raise Interrupted(signum)
    try:
        for s in previous:
            signal.signal(s, on_signal)
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def report_progress(stream: TextIO, step: int, steps: int, sim_time: float,
                    wall: float) -> None:
    """One progress line (a terminal gets it updated in place)."""
    rate = step / wall if wall > 0 else 0.0
    text = f'step {step}/{steps}  sim time {sim_time:8.3f} s  {rate:7.0f} steps/s'
    if stream.isatty():
        stream.write('\r' + text)
    else:
        stream.write(text + '\n')
    stream.flush()


def await_parameters(children: Sequence[Child], events: Events,
                     parameters: dict[str, protocol.Parameters],
                     timeout: float = 2.0) -> dict[str, protocol.Parameters]:
    """``parameters`` once every cndsc child has reported its 'parameters' event (each does
    before it announces ready, so they are due when step 0 starts; at most ``timeout`` [s]
    more); other events met on the way are put back."""
    wanted = sum(len(child.roles) for child in children if not child.external)
    deadline = time.monotonic() + timeout
    later = []
    while len(parameters) < wanted and time.monotonic() < deadline:
        try:
            child, event = events.get(timeout=0.05)
        except queue.Empty:
            continue
        if isinstance(event, protocol.Parameters):
            parameters[event.node] = event
        else:
            later.append((child, event))
    for item in later:
        events.put(item)
    return parameters


def supervise(children: Sequence[Child], events: Events, expected: Mapping[str, int],
              progress: TextIO, steps: int, duration: float, realtime: bool = False,
              on_started: Callable[[dict[str, protocol.Parameters]], object] | None = None,
              known: dict[str, Any] | None = None,
              optional: Mapping[str, Sequence[str]] | None = None) -> dict[str, Any]:
    """Wait until the driving node (role 'plant') reports 'done', then stop in order: the
    graph together once the recorder has what it published, the recorder last.

    Parameters
    ----------
    children : list of Child
        The graph, one child with role 'recorder' (possibly a container of more roles).
    events : queue.Queue
        The children's status events.
    expected : dict
        Topic → messages a complete lockstep run records (the wait for the recorder).
    progress : file
        Where progress lines go.
    steps : int
        N, for the progress lines.
    duration : float
        Simulated time [s], for the last progress line.
    realtime : bool
        The driver skips states on overruns: instead of ``expected``, wait until the
        recorder reported the same counts three times (0.1 s apart) after the end.
    on_started : callable, optional
        ``on_started(parameters)`` when the driver starts step 0, with the 'parameters'
        events of every cndsc node (node name → event); it may raise ExperimentError.
    known : dict, optional
        Filled as the run goes, for the summary of a run that fails: ``node_parameters``
        (as returned), ``step`` (the driver's last reported step), ``recorded`` (the
        recorder's last counts).

    Returns
    -------
    dict
        The 'done' event's real-time statistics (if any), ``node_parameters`` (node name →
        its 'parameters' event: effective values and rmw), ``center_box`` (the states that
        left the controller's RBF center box, :class:`cndsc_core.rbf.CenterBoxWatch`),
        ``live`` (the recorder's live-view counts, None without one), steps, wall times,
        steps/s and published / recorded counts per expected topic.
    """
    recorder = next(c for c in children if c.plays('recorder'))
    expected = dict(expected)
    optional = dict(optional or {})
    lost: list[dict[str, Any]] = []
    children = list(children)

    def drop(name: str, record: dict[str, Any]) -> None:
        """A controller that answers no more: its topics are not waited for."""
        lost.append({'name': name, **record})
        for topic in optional.pop(name, ()):
            expected.pop(topic, None)

    def watch() -> protocol.Event | None:
        for child in [c for c in children if c.name in optional]:
            code = child.process.poll()
            if code is not None:
                children.remove(child)
                drop(child.name, {'exit_code': code, 'cause': child.last_words()})
        event = next_event(events, children)
        if isinstance(event, protocol.MemberFailed):
            drop(event.node, {'step': event.step, 'cause': event.cause})
        return event
    started_at = done = None
    recorded: dict[str, int]
    parameters: dict[str, protocol.Parameters]
    recorded, parameters = {}, {}
    known = {} if known is None else known
    known.update(node_parameters=parameters, step=None, recorded=recorded)
    last_progress = 0.0
    while done is None:
        event = watch()
        if event is None:
            continue
        if isinstance(event, protocol.Parameters):
            parameters[event.node] = event
        elif isinstance(event, protocol.Started):
            started_at = time.monotonic()
            known['step'] = 0
            if on_started is not None:
                on_started(await_parameters(children, events, parameters))
        elif isinstance(event, protocol.Progress):
            known['step'] = event.step
            if time.monotonic() - last_progress > (0.2 if progress.isatty() else 5.0):
                last_progress = time.monotonic()
                report_progress(progress, event.step, steps, event.sim_time, event.wall_time)
        elif isinstance(event, protocol.Recorded):
            recorded = known['recorded'] = event.recorded
        elif isinstance(event, protocol.Done):
            done = event
    known['step'] = steps
    report_progress(progress, steps, steps, duration, done.wall_time)
    if progress.isatty():
        progress.write('\n')
    # A controller that is not a cndsc node reports nothing: its last messages (diagnostics
    # after the last /control) count only once the recorder's counts have settled too.
    settle = realtime or any(c.external for c in children)
    unchanged = 0
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        complete = realtime or all(recorded.get(t, 0) >= n for t, n in expected.items())
        if complete and (not settle or unchanged >= 3):
            break
        event = watch()
        if isinstance(event, protocol.Recorded):
            unchanged = unchanged + 1 if event.recorded == recorded else 0
            recorded = known['recorded'] = event.recorded
    graph = [c for c in children if not c.plays('recorder')]
    for child, code in zip(graph, stop_together(graph)):
        if not stopped_cleanly(child, code, progress):
            raise failure(child, children, events, 'failed while stopping')
    await_recorded(recorder, graph, events)
    if not stopped_cleanly(recorder, recorder.stop(), progress):
        raise failure(recorder, children, events, 'failed while closing the bag')
    while not events.empty():
        child, event = events.get()
        child.took(event)
    if recorder.fault is not None:  # it stopped as asked, but could not write all it held
        fault = recorder.fault_record()
        raise ExperimentError(f'{recorder.name} failed while closing the bag: '
                              f'{fault["message"]}', 1, fault)
    for child in children:
        silent = [role for role in child.roles if role not in child.counts]
        if silent and not child.external:
            message = (f'{child.name} stopped without reporting its counts'
                       + (f' ({", ".join(silent)})' if len(child.roles) > 1 else ''))
            raise ExperimentError(message, 1, {'message': message, 'node': child.name,
                                               'kind': 'fault'})
    published = published_counts(children)
    controller = next((c for c in children if c.plays('controller')), None)
    if controller is not None and controller.external and not realtime:
        # In lockstep the plant finished only after a /control for every step k = 0..N
        # whose state the controller received.
        published.setdefault(topics.CONTROL.name, expected[topics.CONTROL.name])
    recorded = recorder.counts['recorder'].recorded or {}
    live = recorder.counts['recorder'].live
    wall = done.wall_time
    realtime_stats = dict(done.realtime or {})
    if realtime_stats and controller is not None and 'controller' in controller.counts:
        counts = controller.counts['controller']
        realtime_stats.update(controller_held_steps=counts.held_steps or 0,
                              controller_answered_steps=counts.answered_steps,
                              controller_last_answered_step=counts.last_answered_step)
    reported = controller.counts.get('controller') if controller else None
    center_box = (reported.center_box if reported else None) or {}
    return {**realtime_stats, 'node_parameters': parameters, 'center_box': center_box,
            **({'lost_controllers': lost} if lost else {}),
            **_plant_report(children),
            'scheduling': scheduling_summary(children), 'live': live,
            'steps': steps,
            'wall_time_s': wall,
            'steps_per_s': steps / wall if wall else 0.0,
            'orchestrator_wall_s': time.monotonic() - (started_at or time.monotonic()),
            'topics': {name: {'published': published.get(name),
                              'recorded': recorded.get(name, 0)}
                       for name in expected}}


def _plant_report(children: Iterable[Child]) -> dict[str, Any]:
    """The plant's report on the controllers (switches, failures, refused /control), as
    ``controllers_report``; nothing when it made none."""
    for child in children:
        counts = child.counts.get('plant')
        if counts is not None and counts.controllers:
            return {'controllers_report': counts.controllers}
    return {}


def scheduling_summary(children: Iterable[Child]) -> dict[str, dict[str, Any]]:
    """summary.json's ``scheduling``: per process, its nodes and its threads counted by
    policy and priority as the kernel reported them at the stop (e.g. ``{'SCHED_FIFO 80':
    12, 'SCHED_OTHER 0': 1}``); a process that reported none (an external one) is left out."""
    report = {}
    for child in children:
        event = child.scheduling
        if event is None:
            continue
        policies: dict[str, int] = {}
        for thread in event.threads:
            key = f"{thread['policy']} {thread['priority']}"
            policies[key] = policies.get(key, 0) + 1
        report[child.name] = {'nodes': event.nodes, 'threads': policies}
    return report


def known_so_far(children: Sequence[Child], events: Events) -> dict[str, Any]:
    """After every child has stopped: the counts they reported (each 'counts' event still
    queued is taken), the plant's report on the controllers (``controllers_report``, when it
    made one) and the logs given up, for :attr:`ExperimentError.known`."""
    recorded = None
    while not events.empty():
        child, event = events.get()
        child.took(event)
        if isinstance(event, protocol.Recorded) and child.plays('recorder'):
            recorded = event.recorded
    recorder = next((c for c in children if c.plays('recorder')), None)
    live = None
    if recorder is not None and 'recorder' in recorder.counts:
        reported = recorder.counts['recorder'].recorded
        recorded = recorded if reported is None else reported
        live = recorder.counts['recorder'].live
    return {'published': published_counts(children), 'recorded': recorded, 'live': live,
            'scheduling': scheduling_summary(children), **_plant_report(children),
            'log_errors': [c.log_error for c in children if c.log_error]}


def run_graph(commands: Iterable[tuple[Any, ...]], env: Mapping[str, str], log_dir: Path,
              bag_dir: Path, run: Callable[[list[Child], Events], Result]) -> Result:
    """Start ``commands`` as children, call ``run(children, events)`` and return its result;
    on any way out every child is stopped (in order, hurried after a death).

    Parameters
    ----------
    commands : list of (name, role, argv[, external[, stop_by_stdin]])
        In start order (the driver last); ``role`` a tuple for a container of nodes;
        ``external``: not a cndsc node, ``stop_by_stdin``: behind a launch prefix (see
        :class:`Child`).
    env : dict
        The children's environment (:func:`ros_environment`).
    log_dir : Path
        Each child's output goes to ``log_dir/<name>.log``.
    bag_dir : Path
        The recorder's bag, salvaged if the recorder died.
    run : callable
        ``run(children, events) -> result``; raises ExperimentError on failure.

    Raises
    ------
    ExperimentError
        From ``run`` (with what was salvaged of the bag), or for SIGINT / SIGTERM (exit code
        128 + signal number). Any other exception passes through, the children stopped.
    """
    children: list[Child] = []
    events: Events = queue.Queue()
    try:
        with interruptible():
            for name, role, command, *external in commands:
                children.append(Child(name, role, command, env, events, log_dir, *external))
            return run(children, events)
    except Interrupted as interrupted:
        stop_all(children, events)
        name = signal.Signals(interrupted.signum).name
        message = f'interrupted by {name}: nodes stopped, bag closed in {bag_dir}'
        failed = ExperimentError(message + salvage_bag(children, bag_dir),
                                 128 + interrupted.signum,
                                 {'message': message, 'node': None, 'kind': 'interrupted'})
        failed.known = known_so_far(children, events)
        raise failed from None
    except ExperimentError as error:
        stop_all(children, events)
        if error.exit_code == 2:
            raise
        failed = ExperimentError(str(error) + salvage_bag(children, bag_dir),
                                 error.exit_code, error.fault)
        failed.known = known_so_far(children, events)
        raise failed from None
    except BaseException:
        stop_all(children, events, hurry=True)
        raise
