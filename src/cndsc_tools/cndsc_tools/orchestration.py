"""Start the node graph as child processes, run one experiment, stop everything cleanly.

No rclpy here: the orchestrator manages processes. Each child is a node started as
``python -m <module> --ros-args --params-file ...`` with the run's own ROS_DOMAIN_ID and
localhost-only discovery; it reports to the orchestrator by ``CNDSC {json}`` lines on its
stdout (ready, started, progress, done, recorded, counts).

The stop sequence loses nothing: after the plant's last step the orchestrator waits until
the recorder has every message the graph published, then stops plant, reference and
controller, and the recorder last, and finally compares published and recorded counts
per topic.
"""

import collections
import ctypes
import fcntl
import json
import math
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from cndsc_analysis.analysis import compute_metrics
from cndsc_analysis.bag import BagError, read_run
from cndsc_analysis.recovery import RecoveryError, recover_bag
from cndsc_core import topics
from cndsc_core.dsc import CONTROLLER_KINDS
from cndsc_core.timebase import period_ns
from cndsc_tools.output_dir import OutputDirError, check_output_dir
from cndsc_tools.presets import PresetError, check_params_file, example_presets, write_params_file

__all__ = ['ExperimentSpec', 'ExperimentError', 'NODE_MODULES', 'DomainLease',
           'run_experiment', 'expected_counts']

#: Python module of each node, by node name.
NODE_MODULES = {
    'plant': 'cndsc_plant.plant_node',
    'reference': 'cndsc_reference.reference_node',
    'dsc_pe': 'cndsc_controller.dsc_pe_node',
    'dsc_classic': 'cndsc_controller.dsc_classic_node',
    'recorder': 'cndsc_runtime.recorder_node',
}
ROLES = ['plant', 'reference', 'controller', 'recorder']
#: Metrics of the bag that go into summary.json.
SUMMARY_METRICS = ('rms_e1', 'rms_e1_second_half', 'max_abs_e1_after_1s', 'iae_e1', 'max_abs_u')
MODES = ('lockstep', 'realtime')
#: The option that sets each node parameter the run itself sets (its params file comes
#: last, so a user's value in --params would be overridden silently: it is refused).
RUN_OPTIONS = {
    'rate': '--rate', 'duration': '--duration', 'mode': '--mode',
    'step_timeout': '--step-timeout', 'clock_period_steps': '--clock-period-steps',
    'realtime_priority': '--realtime-priority', 'graph_roles': 'nothing (the graph is fixed)',
    'output': '--out', 'use_sim_time': 'nothing (every node but the plant is on sim time)',
}
#: /clock every this many steps in real time unless --clock-period-steps says otherwise:
#: each /clock costs three deliveries; at 1 kHz, 10 took the fresh ratio from ~97 % to ~99 %.
REALTIME_CLOCK_PERIOD_STEPS = 10
#: SCHED_FIFO priority of the plant and the controller in real time where the OS allows it.
REALTIME_PRIORITY = 80
STOP_GRACE_S = 5.0
#: After a node has died, how long [s] each other graph node gets from SIGTERM to exit before
#: SIGKILL (it normally takes 0.02-0.15 s), and the time [s] by which the recorder, stopped
#: after them, must be gone too (it gets what is left, at least HURRIED_RECORDER_GRACE_S).
#: A node killed while it held the lock of its shared-memory port (Fast DDS's SHM transport,
#: which rmw_fastrtps always adds on ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) leaves it
#: locked: every later send to it waits out Fast DDS's 1 s lock timeout, and peers stuck in
#: one DDS call after another took 2-3 s to stop (py-spy: SharedMemManager::Port::try_push
#: in a publish; the recorder in DataReaderImpl::read_or_take). rclpy holds the GIL there,
#: so no thread of the node itself can end it. A recorder killed so leaves its bag to
#: _salvage.
HURRIED_STOP_GRACE_S = 0.8
HURRIED_STOP_LIMIT_S = 1.5
HURRIED_RECORDER_GRACE_S = 0.4
#: At most this long [s] the recorder may take, after the graph stopped, to report what the
#: nodes last published (it reports every 0.1 s) before it is stopped too; after a node's
#: death, HURRIED_CATCH_UP_S (a recorder stuck in DDS would hold the stop up).
RECORDER_CATCH_UP_S = 1.0
HURRIED_CATCH_UP_S = 0.3
#: A node's own one-line errors (node_support.run_node).
_OWN_ERROR = re.compile(r'^\w+Node: (FAULT|bad parameter|bad arguments):')
#: Written into every run directory; --overwrite replaces only directories that hold it.
RUN_MARKER = 'run_params.yaml'


class ExperimentError(RuntimeError):
    """The run could not start or did not complete; ``exit_code`` is the script's."""

    def __init__(self, message, exit_code=1):
        super().__init__(message)
        self.exit_code = exit_code


@dataclass
class ExperimentSpec:
    """What to run (the arguments of ``run_experiment.py``).

    Attributes
    ----------
    example : int
        Paper example 1-3 (plant preset and the known g_i of the controller).
    controller : str
        'dsc_pe' or 'dsc_classic'.
    duration : float
        Simulated time [s].
    out : Path
        Run directory to create: ``bag/``, ``summary.json``, ``run_params.yaml``, ``logs/``.
    rate : float
        Step rate [Hz].
    mode : str
        'lockstep' (or 'realtime').
    params : list of Path
        Extra ROS parameter files, applied after the presets.
    overwrite : bool
        Replace an existing ``out``.
    domain_id : int or None
        ROS_DOMAIN_ID; None takes a free one (see :class:`DomainLease`).
    reference : str
        Reference preset name (sine, sum_of_sines, filtered_step).
    step_timeout : float
        Wall seconds a node waits for a message of the current step.
    """

    example: int
    controller: str
    duration: float
    out: Path
    rate: float = 1000.0
    mode: str = 'lockstep'
    params: list = field(default_factory=list)
    overwrite: bool = False
    domain_id: int = None
    reference: str = 'sine'
    step_timeout: float = 5.0
    clock_period_steps: int = None
    realtime_priority: int = None

    def check(self):
        """Raise ExperimentError (exit 2) naming the bad argument."""
        if self.example not in (1, 2, 3):
            raise ExperimentError(f'--example: must be 1, 2 or 3 (got {self.example})', 2)
        if self.controller not in CONTROLLER_KINDS:
            raise ExperimentError(f'--controller: must be one of '
                                  f'{", ".join(CONTROLLER_KINDS)} (got {self.controller})', 2)
        if self.mode not in MODES:
            raise ExperimentError(f'--mode: must be one of {", ".join(MODES)} '
                                  f'(got {self.mode})', 2)
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ExperimentError(f'--duration: must be a finite number > 0 s '
                                  f'(got {self.duration})', 2)
        try:
            period = period_ns(self.rate, '--rate')
        except ValueError as error:
            raise ExperimentError(str(error), 2) from None
        steps = self.duration * 1e9 / period
        if abs(steps - round(steps)) > 1e-6:
            raise ExperimentError(f'--duration: {self.duration} s is not a whole number of '
                                  f'steps at {self.rate} Hz', 2)
        run = run_sections(self, Path(self.out) / 'bag', 0)
        for path in self.params:
            try:
                sections = check_params_file(path, list(NODE_MODULES))
            except PresetError as error:
                raise ExperimentError(f'--params: {error}', 2) from None
            for node, section in sections.items():
                for name in section['ros__parameters']:
                    if name in run.get(node, {}) or name == 'use_sim_time':
                        raise ExperimentError(
                            f'--params: {path}: {node}.{name} is set by the run (a value '
                            f'here would be overridden); use {RUN_OPTIONS[name]}', 2)
        try:
            check_output_dir(self.out, self.overwrite, RUN_MARKER)
        except OutputDirError as error:
            raise ExperimentError(str(error), 2) from None
        if self.clock_period_steps is not None and not (
                isinstance(self.clock_period_steps, int)
                and 1 <= self.clock_period_steps <= max(1, self.steps)):
            raise ExperimentError(f'--clock-period-steps: must be a whole number from 1 to the '
                                  f'step count {self.steps} (got {self.clock_period_steps})', 2)
        if self.realtime_priority is not None:
            if not (isinstance(self.realtime_priority, int) and 0 <= self.realtime_priority
                    <= 99):
                raise ExperimentError(f'--realtime-priority: must be 0 (normal scheduling) or '
                                      f'a SCHED_FIFO priority 1-99 (got '
                                      f'{self.realtime_priority})', 2)
            refused = fifo_refused(self.realtime_priority)
            if refused:
                raise ExperimentError(f'--realtime-priority: {self.realtime_priority} needs '
                                      f'SCHED_FIFO, which this user may not use ({refused}); '
                                      'run as root or with CAP_SYS_NICE or an rtprio limit '
                                      '(ulimit -r), or pass 0', 2)
        if self.domain_id is not None and not 0 <= self.domain_id <= 232:
            raise ExperimentError(f'--domain-id: must be 0..232 (got {self.domain_id})', 2)

    @property
    def steps(self):
        """N: the run has states k = 0..N."""
        return round(self.duration * 1e9 / period_ns(self.rate))

    @property
    def clock_period(self):
        """P: /clock every P steps (--clock-period-steps; default 1, in real time 10)."""
        if self.clock_period_steps is not None:
            return self.clock_period_steps
        return 1 if self.mode == 'lockstep' else min(REALTIME_CLOCK_PERIOD_STEPS,
                                                     max(1, self.steps))

    def priority(self):
        """SCHED_FIFO priority of the critical nodes, and why (--realtime-priority; default
        0 in lockstep, in real time REALTIME_PRIORITY where the OS allows it, else 0)."""
        if self.realtime_priority is not None:
            return self.realtime_priority, 'as asked'
        if self.mode == 'lockstep':
            return 0, 'lockstep needs no priority'
        refused = fifo_refused(REALTIME_PRIORITY)
        if refused:
            return 0, f'SCHED_FIFO refused here ({refused}): normal scheduling'
        return REALTIME_PRIORITY, 'SCHED_FIFO permitted'


def fifo_refused(priority):
    """'' when a process of this user may use SCHED_FIFO at ``priority``, else the reason
    (tried in a throwaway child process)."""
    if not priority:
        return ''
    probe = subprocess.run(
        [sys.executable, '-c', 'import os, sys\ntry:\n    os.sched_setscheduler(0, '
         f'os.SCHED_FIFO, os.sched_param({int(priority)}))\nexcept OSError as e:\n'
         '    sys.exit(e.strerror)'], capture_output=True, text=True, timeout=30)
    return '' if probe.returncode == 0 else (probe.stderr.strip() or 'refused')


def expected_counts(steps, clock_period_steps=1):
    """Messages each recorded topic carries in a complete lockstep run of N = ``steps``."""
    counts = {t.name: steps + 1 for t in topics.RECORDED_TOPICS}
    counts[topics.CLOCK.name] = steps // clock_period_steps + 1
    return counts


class DomainLease:
    """An exclusive ROS_DOMAIN_ID for this run, held by a lock file until released.

    Two orchestrators (or tests) on one machine never take the same id, so they never
    hear each other. Ids 1..200 are searched from a pid-derived start.
    """

    def __init__(self, domain_id=None):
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

    def release(self):
        """Give the id back."""
        self._handle.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def ros_environment(domain_id):
    """The children's environment: own domain, localhost discovery, unbuffered output."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    env.pop('ROS_LOCALHOST_ONLY', None)
    return env


def _child_setup():
    """In the child: own session (Ctrl-C reaches only the orchestrator), and SIGTERM if the
    orchestrator itself dies, so no node outlives it."""
    os.setsid()
    libc = ctypes.CDLL('libc.so.6', use_errno=True)
    libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class Child:
    """One node process, its status events and the tail of what it printed."""

    def __init__(self, name, role, command, env, events, log_dir):
        self.name, self.role = name, role
        self.log_path = log_dir / f'{name}.log'
        self.tail = collections.deque(maxlen=12)
        self.counts = None
        self._log = open(self.log_path, 'w', buffering=1)
        self.process = subprocess.Popen(command, env=env, stdin=subprocess.DEVNULL,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                        text=True, bufsize=1, preexec_fn=_child_setup)
        self._threads = [threading.Thread(target=self._read, args=(stream, events), daemon=True)
                         for stream in (self.process.stdout, self.process.stderr)]
        for thread in self._threads:
            thread.start()

    def _read(self, stream, events):
        for line in stream:
            self._log.write(line)
            if line.startswith('CNDSC '):
                try:
                    event = json.loads(line[6:])
                except json.JSONDecodeError:
                    continue
                events.put((self, event))
            elif line.strip():
                self.tail.append(line.rstrip())

    def last_words(self):
        """What the child printed last: its own error line(s) if it printed any (rclpy's
        callback dump around them is left in the log), else the tail of its output."""
        own = [line for line in self.tail if _OWN_ERROR.match(line)]
        return '\n'.join(own or self.tail) or '(nothing printed)'

    def stop(self, grace=STOP_GRACE_S):
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit code."""
        return stop_together([self], grace)[0]

    def _finish(self):
        code = self.process.wait()
        for thread in self._threads:
            thread.join(2.0)
        self._log.close()
        return code


def stop_together(children, grace=STOP_GRACE_S, hurry=False):
    """Stop several children at once: SIGINT to all, then SIGTERM, then SIGKILL to those
    still running, each after its wait (``grace``, then 2 s); a process's DDS tear-down takes
    a few tenths of a second, so one at a time would add them up. ``hurry`` (a node has
    died): SIGTERM first (a node then goes without waiting for its readers'
    acknowledgements, see node_support.run_node), SIGKILL after ``grace``. Returns the exit
    codes."""
    if hurry:
        escalation = [(signal.SIGTERM, grace), (signal.SIGKILL, 2.0)]
    else:
        escalation = [(signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)]
    for sig, wait in escalation:
        running = [c for c in children if c.process.poll() is None]
        if not running:
            break
        for child in running:
            child.process.send_signal(sig)
        deadline = time.monotonic() + wait
        for child in running:
            try:
                child.process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                continue
    return [child._finish() for child in children]


class _Interrupted(Exception):
    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def run_sections(spec, bag_dir, priority):
    """The run's own node parameters, ``{node: {name: value}}``: written as the last params
    file, so they win over the presets."""
    run = {'rate': float(spec.rate), 'graph_roles': ROLES, 'mode': spec.mode}
    clock = {'clock_period_steps': spec.clock_period}
    critical = {'realtime_priority': int(priority)}  # the critical path of a step
    return {
        'plant': {**run, **clock, **critical, 'duration': float(spec.duration),
                  'step_timeout': float(spec.step_timeout)},
        'reference': {**run, **clock, 'duration': float(spec.duration)},
        spec.controller: {**run, **critical, 'step_timeout': float(spec.step_timeout)},
        'recorder': {'output': str(bag_dir), 'graph_roles': ROLES},
    }


def _commands(spec, run_params):
    files = [str(p) for p in example_presets(spec.example, spec.reference)]
    files += [str(p) for p in spec.params] + [str(run_params)]
    args = [a for f in files for a in ('--params-file', f)]

    def command(node, sim_time):
        extra = ['-p', 'use_sim_time:=true'] if sim_time else []
        return [sys.executable, '-m', NODE_MODULES[node], '--ros-args', *args, *extra]
    # Start order: recorder first (it must hear step 0), the plant last (it drives).
    return [('recorder', 'recorder', command('recorder', False)),
            (spec.controller, 'controller', command(spec.controller, True)),
            ('reference', 'reference', command('reference', True)),
            ('plant', 'plant', command('plant', False))]


def _progress(stream, step, steps, sim_time, wall):
    rate = step / wall if wall > 0 else 0.0
    text = f'step {step}/{steps}  sim time {sim_time:8.3f} s  {rate:7.0f} steps/s'
    if stream.isatty():
        stream.write('\r' + text)
    else:
        stream.write(text + '\n')
    stream.flush()


def summary_metrics(bag_dir):
    """Tracking metrics of a finished run, read back from its bag."""
    try:
        metrics = compute_metrics(read_run(bag_dir))
    except BagError as error:
        raise ExperimentError(f'the run finished but its bag is unreadable: {error}') from None
    return {name: metrics[name] for name in SUMMARY_METRICS}


def run_experiment(spec, progress=sys.stderr):
    """Run one experiment; return the summary dict (also written to ``out/summary.json``).

    Parameters
    ----------
    spec : ExperimentSpec
    progress : file
        Where progress lines go (a terminal gets one updating line).

    Raises
    ------
    ExperimentError
        Bad arguments (exit 2), a node that failed or died (exit 1), a count mismatch
        (exit 1), or SIGINT / SIGTERM (exit 130 / 143).
    """
    spec.check()
    out = Path(spec.out)
    created = not out.exists()
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    (out / 'logs').mkdir()
    bag_dir = out / 'bag'
    run_params = out / RUN_MARKER
    priority, priority_reason = spec.priority()
    write_params_file(run_params, run_sections(spec, bag_dir, priority))
    try:
        commands = _commands(spec, run_params)
    except PresetError as error:
        shutil.rmtree(out)
        raise ExperimentError(str(error), 2) from None

    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def on_signal(signum, _frame):
        raise _Interrupted(signum)

    lease = DomainLease(spec.domain_id)
    children = []
    events = queue.Queue()
    try:
        for s in previous:
            signal.signal(s, on_signal)
        env = ros_environment(lease.domain_id)
        for name, role, command in commands:
            children.append(Child(name, role, command, env, events, out / 'logs'))
        summary = _supervise(spec, children, events, progress)
    except _Interrupted as interrupted:
        _stop_all(children, events)
        name = signal.Signals(interrupted.signum).name
        raise ExperimentError(f'interrupted by {name}: nodes stopped, bag closed in '
                              f'{bag_dir}{_salvage(children, bag_dir)}',
                              128 + interrupted.signum) from None
    except ExperimentError as error:
        _stop_all(children, events)
        if error.exit_code == 2 and created:
            shutil.rmtree(out, ignore_errors=True)  # bad parameter: leave nothing behind
            raise
        raise ExperimentError(str(error) + _salvage(children, bag_dir),
                              error.exit_code) from None
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        lease.release()
    summary.update(example=spec.example, controller=spec.controller, mode=spec.mode,
                   rate_hz=float(spec.rate), duration_s=float(spec.duration),
                   domain_id=lease.domain_id, bag=str(bag_dir),
                   clock_period_steps=spec.clock_period, realtime_priority=priority,
                   realtime_priority_reason=priority_reason)
    summary.update(summary_metrics(bag_dir))
    temporary = out / 'summary.json.tmp'
    temporary.write_text(json.dumps(summary, indent=2) + '\n')
    temporary.replace(out / 'summary.json')
    mismatched = [name for name, c in summary['topics'].items()
                  if c['published'] != c['recorded']]
    if mismatched:
        raise ExperimentError(f'recorded counts differ from published counts on '
                              f'{", ".join(mismatched)} (see {out / "summary.json"})', 1)
    return summary


def _salvage(children, bag_dir):
    """If the recorder died, its bag has no metadata.yaml and no MCAP summary: recover the
    complete messages (cndsc_analysis.recovery) and say how much was kept."""
    recorder = next((c for c in children if c.role == 'recorder'), None)
    if recorder is None or recorder.process.returncode in (0, 2) or not bag_dir.is_dir() \
            or (bag_dir / 'metadata.yaml').exists() or not any(bag_dir.glob('*.mcap')):
        return ''
    try:
        kept = recover_bag(bag_dir)
    except (RecoveryError, OSError) as error:
        return f'\nbag not recoverable: {error}'
    return (f'\nbag recovered: {kept["messages"]} complete messages kept ('
            + ', '.join(f'{t} {n}' for t, n in kept['topics'].items())
            + f'); damaged original: {kept["damaged"]}')


def _stop_all(children, events, hurry=False):
    """Stop every child still running: the graph first (together); then, once the recorder
    holds all they say they published (or after RECORDER_CATCH_UP_S), the recorder.
    ``hurry`` (a node has died): SIGTERM, nobody waits for acknowledgements the dead node will
    never send, and whoever is still running after HURRIED_STOP_GRACE_S (the graph) or at
    HURRIED_STOP_LIMIT_S (the recorder) is killed. Returns the names of the nodes that had
    to be killed."""
    started = time.monotonic()
    graph = [c for c in children if c.role != 'recorder']
    was_running = [c for c in children if c.process.poll() is None]
    stop_together(graph, HURRIED_STOP_GRACE_S if hurry else STOP_GRACE_S, hurry)
    recorder = next((c for c in children if c.role == 'recorder'), None)
    if recorder is not None:
        _await_recorded(recorder, graph, events,
                        HURRIED_CATCH_UP_S if hurry else RECORDER_CATCH_UP_S)
        left = started + HURRIED_STOP_LIMIT_S - time.monotonic()
        stop_together([recorder], max(HURRIED_RECORDER_GRACE_S, left) if hurry
                      else STOP_GRACE_S, hurry)
    return [c.name for c in was_running if c.process.returncode == -signal.SIGKILL]


def _published(children):
    """Messages per topic the children reported as published (those that reported)."""
    published = {}
    for child in children:
        published.update((child.counts or {}).get('published', {}))
    return published


def _await_recorded(recorder, graph, events, limit=RECORDER_CATCH_UP_S):
    """After the graph has stopped: wait until the recorder reports at least the counts the
    graph's nodes reported as published (their last messages may still be in flight when
    they exit), at most ``limit`` [s]. Keeps every 'counts' event."""
    deadline = time.monotonic() + limit
    recorded = {}
    while recorder.process.poll() is None:
        published = _published(graph)
        if published and all(recorded.get(t, 0) >= n for t, n in published.items()):
            return
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return
        try:
            child, event = events.get(timeout=min(remaining, 0.05))
        except queue.Empty:
            continue
        if event['event'] == 'counts':
            child.counts = event
        elif event['event'] == 'recorded' and child is recorder:
            recorded = event['recorded']


def _failure(child, children, events, what):
    others = [c for c in children if c is not child]
    killed = _stop_all(others, events, hurry=True)
    child.stop(0.5)
    bad_parameter = child.process.returncode == 2
    # A bad parameter is the whole story (one line): nothing ran, whoever had to be killed.
    stuck = (f'\n{", ".join(killed)} did not stop in time after SIGTERM (stuck in DDS, e.g. '
             f'sending to the dead node\'s shared-memory port) and '
             f'{"was" if len(killed) == 1 else "were"} killed'
             if killed and not bad_parameter else '')
    return ExperimentError(f'{child.name} {what} (exit code {child.process.returncode}); '
                           f'its last words:\n{child.last_words()}{stuck}',
                           2 if bad_parameter else 1)


def _next_event(events, children):
    """The next status event, or None after 0.1 s; a child that has exited is a failure."""
    for child in children:
        if child.process.poll() is not None:
            raise _failure(child, children, events, 'stopped before the run completed')
    try:
        return events.get(timeout=0.1)[1]
    except queue.Empty:
        return None


def _stopped(child, code, stream):
    """Whether ``child`` stopped as asked: exit code 0, or SIGALRM, by which a node ends its
    exit-time clean-up when it hangs (node_support.EXIT_LIMIT_S), after it has released
    everything and reported its counts (then a warning on ``stream``)."""
    if code == -signal.SIGALRM:
        stream.write(f'warning: {child.name}: its exit-time clean-up hung and was cut short '
                     f'(SIGALRM) after it had stopped\n')
    return code in (0, -signal.SIGALRM)


def _supervise(spec, children, events, progress):
    """Wait for the run to complete; stop in order; return counts and timings."""
    steps = spec.steps
    recorder = next(c for c in children if c.role == 'recorder')
    started_at = done = None
    recorded = {}
    last_progress = 0.0
    while done is None:
        event = _next_event(events, children)
        if event is None:
            continue
        kind = event['event']
        if kind == 'started':
            started_at = time.monotonic()
        elif kind == 'progress' and time.monotonic() - last_progress > (
                0.2 if progress.isatty() else 5.0):
            last_progress = time.monotonic()
            _progress(progress, event['step'], steps, event['sim_time'], event['wall_time'])
        elif kind == 'recorded':
            recorded = event['recorded']
        elif kind == 'done':
            done = event
    _progress(progress, steps, steps, spec.duration, done['wall_time'])
    if progress.isatty():
        progress.write('\n')
    # Lockstep: every count is known. Real time: the plant skips states on overruns, so wait
    # until the recorder has reported the same counts three times (0.1 s apart) after the end.
    expected = expected_counts(steps, spec.clock_period)
    unchanged = 0
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        if spec.mode == 'lockstep' and all(recorded.get(t, 0) >= n for t, n in expected.items()):
            break
        if spec.mode == 'realtime' and unchanged >= 3:
            break
        event = _next_event(events, children)
        if event is not None and event['event'] == 'recorded':
            unchanged = unchanged + 1 if event['recorded'] == recorded else 0
            recorded = event['recorded']
    graph = [c for c in children if c.role != 'recorder']
    for child, code in zip(graph, stop_together(graph)):
        if not _stopped(child, code, progress):
            raise _failure(child, children, events, 'failed while stopping')
    _await_recorded(recorder, graph, events)
    if not _stopped(recorder, recorder.stop(), progress):
        raise _failure(recorder, children, events, 'failed while closing the bag')
    while not events.empty():
        child, event = events.get()
        if event['event'] == 'counts':
            child.counts = event
    for child in children:
        if child.counts is None:
            raise ExperimentError(f'{child.name} stopped without reporting its counts', 1)
    published = _published(children)
    recorded = recorder.counts['recorded']
    wall = done['wall_time']
    realtime = done.get('realtime', {})
    if realtime:
        controller = next(c for c in children if c.role == 'controller')
        realtime['controller_held_steps'] = controller.counts.get('held_steps', 0)
    return {**realtime, 'steps': steps, 'wall_time_s': wall,
            'steps_per_s': steps / wall if wall else 0.0,
            'orchestrator_wall_s': time.monotonic() - (started_at or time.monotonic()),
            'topics': {name: {'published': published.get(name, 0),
                              'recorded': recorded.get(name, 0)}
                       for name in expected}}
