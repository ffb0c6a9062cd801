"""A node process from start to exit: ``main()`` of every node (:func:`run_node`), several
nodes in one process (:func:`run_nodes`), the spin loop, the signals, the stop that loses
nothing and a teardown that cannot hang (Jazzy's shutdown pattern)."""

import faulthandler
import gc
import os
import signal
import sys
import threading
import time
import traceback

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from cndsc_core import protocol
from cndsc_core.checks import GraphFault, ParameterError
from cndsc_runtime.dds import use_fastdds_profile
from cndsc_runtime.handshake import status
from cndsc_runtime.messaging import wall_timer
from cndsc_runtime.parameters import short_error
from cndsc_runtime.scheduling import thread_report, use_realtime_priority

__all__ = ['run_node', 'run_nodes', 'limit_time_left', 'EXECUTORS', 'SPIN_SLICE_S',
           'TEARDOWN_LIMIT_S', 'EXIT_LIMIT_S']

#: Executors a node can spin on (parameter ``executor``); events is the fastest here
#: (docs/performance.md).
EXECUTORS = {'events': EventsExecutor, 'single': SingleThreadedExecutor}
#: EventsExecutor runs no callback in a wait without timeout (rclpy 7.1): spin in slices.
SPIN_SLICE_S = 0.1
#: How often [s] a spin without polls looks whether a signal asked for the stop.
STOP_CHECK_S = 0.02

#: Wall time [s] the teardown after the spin loop (destroy the node, shut rclpy down, free
#: the DDS participant) may take before the process exits anyway; within the supervisor's
#: SIGINT grace (cndsc_tools.supervision.STOP_GRACE_S).
TEARDOWN_LIMIT_S = 3.0
#: Wall time [s] the interpreter's and Fast DDS's exit-time clean-up may take after the
#: teardown before SIGALRM ends the process. The clean-up must run: it removes the node's
#: shared-memory segments from /dev/shm. The supervisor accepts this SIGALRM as a stop.
EXIT_LIMIT_S = 2.0

#: At a stop, how long [s] a node waits for every live reader to acknowledge what it published
#: (within one 0.5 s heartbeat period of FASTDDS_PROFILE, a repaired sample included); a
#: reader that died without leaving (kill -9) never acknowledges, so this bounds the wait.
ACK_WAIT_S = 1.0
#: '1' (set by the orchestrator behind a launch prefix): stop on the signal names on stdin.
STOP_ON_STDIN_VARIABLE = 'CNDSC_STOP_ON_STDIN'

#: rcl's error type (a node's bad --ros-args surface as one when it is built).
RCLError = _rclpy.RCLError


def run_node(node_class, args=None):
    """``main()`` of every node: build, spin, report, shut down (Jazzy pattern).

    A node whose attribute ``paced`` is true defines ``poll()``: called after every
    ``spin_once``, it does the node's own timed work and returns the timeout [s] of the next
    ``spin_once`` (a deadline loop without a timer thread: the plant's real-time mode).
    Without such a node the spin stays inside the executor between callbacks.

    SIGINT stops the node in order: it waits (at most ACK_WAIT_S) until its readers have
    acknowledged everything it published, closes (counts reported, the recorder's bag
    closed), tears down (destroy the node, shut rclpy down) and exits through the exit-time
    clean-up. SIGTERM stops it at once (the orchestrator's choice when a node has died): it
    closes and ends with ``os._exit``, DDS teardown left to the OS as after a kill -9 (after a
    peer's death DDS calls can stall, see supervision.HURRIED_STOP_GRACE_S). SIGUSR1 prints
    the Python stack of every thread on stderr (for a node that seems stuck).

    What the node tells people goes through ROS logging (rcutils: stderr, /rosout): a bad
    parameter or a fault is one ERROR line of the logger named after the node class, e.g.
    ``[ERROR] [<time>] [PlantNode]: bad parameter: x0: ...``; the orchestrator's channel is
    apart, the ``CNDSC {json}`` lines on stdout (:func:`status`).

    Exit codes: 0 after a stop by SIGINT / SIGTERM, 2 for a bad parameter (one line naming
    it), 1 for a fault during the run; killed by SIGALRM (-14) if the exit-time clean-up
    hung past EXIT_LIMIT_S. Once the node is built, this never returns: the process exits.
    """
    return run_nodes([(node_class, {})], args)


def run_nodes(nodes, args=None):
    """:func:`run_node` for several nodes in one process (composition,
    :mod:`cndsc_runtime.container`): built in the order given, spun on one executor, and at
    a stop closed in the same order once every node's readers have acknowledged (so a
    recorder given last drains what the others published before its bag closes).

    Parameters
    ----------
    nodes : list of (type, dict)
        Each node's class and the keyword arguments it is built with (``cli_args``,
        ``use_global_arguments``: each node's own --ros-args).
    args : list of str, optional
        The process's own arguments for ``rclpy.init``.

    The nodes share the executor kind (parameter ``executor``, which they must agree on) and
    the process's scheduling: the highest ``realtime_priority`` of any of them. A fault or a
    bad parameter is reported with the class of the node it came from (the innermost frame
    of the traceback that belongs to one of them) and a 'failed' status event naming it.
    """
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    use_fastdds_profile()
    # Our own SIGINT / SIGTERM handlers only ask the spin loop to end: rclpy's would shut the
    # context down at once, and a callback between two publishes would lose the second one.
    stop = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda number, _frame: stop.append(number))
    if os.environ.get(STOP_ON_STDIN_VARIABLE) == '1':
        threading.Thread(target=_stop_on_stdin, args=(stop,), daemon=True).start()
    label = nodes[0][0].__name__
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as error:  # rcl's argument / params-file errors
        print(f'{label}: bad arguments: {short_error(error)}', file=sys.stderr, flush=True)
        return 2
    built = _build(nodes)
    code = 0
    try:
        executor = EXECUTORS[_shared_executor(built)]()
        for node in built:
            executor.add_node(node)
            for companion in getattr(node, 'companions', ()):  # e.g. the controller manager
                executor.add_node(companion)
        use_realtime_priority(max(node.get_parameter('realtime_priority').value
                                  for node in built))
        polls = [node.poll for node in built if getattr(node, 'paced', False)]
        # What exists now (modules, the nodes, the laws' arrays) is never garbage: moved out
        # of the collector's reach, so that its full collections walk only what the run
        # allocates (they walked every object of numpy, rclpy and scipy; docs/performance.md).
        gc.freeze()
        if polls:
            _spin_paced(executor, polls, stop)
        else:
            _spin_until_stopped(executor, built[0], stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParameterError as error:
        label = _report_failure(built, error)
        rclpy.logging.get_logger(label).error(f'bad parameter: {error}')
        code = 2
    except GraphFault as error:
        label = _report_failure(built, error, fault=True)
        rclpy.logging.get_logger(label).error(f'FAULT: {error}')
        code = 1
    except Exception as error:  # a bug, e.g. a plugin's: its traceback, and whose it is
        label = _report_failure(built, error)
        raise
    finally:
        hurried = signal.SIGTERM in stop
        # What the kernel gave each thread (DDS's included), for summary.json.
        status(protocol.Scheduling(nodes=[node.get_name() for node in built],
                                   threads=thread_report()))
        if not hurried:
            _await_acknowledged(built)
        for node in built:
            node.close()
        if hurried:
            _exit_now(code)
        _tear_down(built, label, code)
    limit_time_left(EXIT_LIMIT_S)  # the exit-time clean-up below removes the /dev/shm segment
    sys.exit(code)


def _spin_paced(executor, polls, stop):
    """Spin one callback at a time, each followed by every node's ``poll()``, whose smallest
    answer is the next wait's timeout (a deadline loop: the real-time plant's ticks)."""
    timeout = SPIN_SLICE_S
    while rclpy.ok() and not stop:
        executor.spin_once(timeout_sec=timeout)
        timeout = min(poll() for poll in polls)


def _spin_until_stopped(executor, node, stop):
    """Spin inside the executor (no return to Python between callbacks, about a tenth of a
    composed graph's time per step) until a stop is asked for: a wall timer of ``node``
    completes the future the executor waits on once ``stop`` holds a signal, so the spin
    ends between two callbacks (a signal handler itself touches no future: its lock could
    be held by the code the handler interrupted)."""
    stopped = Future()

    def check_stop():
        if stop and not stopped.done():
            stopped.set_result(stop[0])
    timer = wall_timer(node, STOP_CHECK_S, check_stop)
    try:
        while rclpy.ok() and not stopped.done():
            executor.spin_until_future_complete(stopped, timeout_sec=SPIN_SLICE_S)
    finally:
        node.destroy_timer(timer)


def _build(nodes):
    """Build every node in order; on a bad parameter or bad arguments of one, close those
    built (a recorder's bag is closed) and exit 2 at once: a node whose __init__ failed holds
    nothing of value, and freeing its DDS entities can hang, so they are left to the OS, as
    after a kill -9."""
    built = []
    for node_class, options in nodes:
        try:
            built.append(node_class(**options))
        except ParameterError as error:
            message = f'bad parameter: {error}'
            status(_bad_parameter(node_class, error))
        except RCLError as error:  # a node's own --ros-args (composition)
            message = f'bad arguments: {short_error(error)}'
        else:
            continue
        rclpy.logging.get_logger(node_class.__name__).error(message)
        for node in built:
            node.close()
        _exit_now(2)
    return built


def _shared_executor(nodes):
    """The executor kind every node asked for (ParameterError if they differ)."""
    kinds = {node.get_parameter('executor').value for node in nodes}
    if len(kinds) > 1:
        raise ParameterError(f'executor: nodes in one process share one executor (got '
                             f'{", ".join(sorted(kinds))})')
    return kinds.pop()


def _bad_parameter(node_class, error, node=None):
    """The 'fault' event (kind 'bad_parameter') of the ParameterError ``error`` of a node
    of ``node_class`` (its class attribute ``role``; ``node`` its name, None if it was not
    built): the orchestrator finds the parameter's section by role and parameter."""
    return protocol.Fault(kind='bad_parameter', node=node, message=str(error),
                          role=getattr(node_class, 'role', None), parameter=error.parameter)


def _report_failure(nodes, error, fault=False):
    """The class name of the node ``error`` came from (innermost frame of its traceback whose
    ``self`` is one of ``nodes``; else the first node); with several nodes in the process,
    also announced in a 'failed' status naming it (a node's own process needs none). A
    ``fault`` (a GraphFault) is announced in a 'fault' status: its kind (the class attribute
    ``kind`` of the fault, e.g. 'divergence', 'stale_control', 'step_timeout'; 'fault' when it
    has none), the node's name, the fault line and, when the fault carries them (attribute
    ``statistics``, e.g. the real-time plant's), the run's statistics so far; a ParameterError
    in a 'fault' status of kind 'bad_parameter' (:func:`_bad_parameter`)."""
    culprit = nodes[0]
    for frame, _line in traceback.walk_tb(error.__traceback__):
        owner = frame.f_locals.get('self')
        if any(owner is node for node in nodes):
            culprit = owner
    if fault:
        statistics = getattr(error, 'statistics', None)
        status(protocol.Fault(kind=getattr(error, 'kind', 'fault'), node=culprit.get_name(),
                              message=str(error), statistics=statistics or None))
    elif isinstance(error, ParameterError):
        status(_bad_parameter(type(culprit), error, culprit.get_name()))
    if len(nodes) > 1:
        status(protocol.Failed(node=culprit.get_name()))
    return type(culprit).__name__


def _stop_on_stdin(stop):
    """Behind a launch prefix (ssh passes no signal on): each line SIGINT or SIGTERM on stdin
    asks for that stop; the end of stdin (the prefix, e.g. the ssh connection, has gone)
    for the hurried one."""
    for line in sys.stdin:
        name = line.strip()
        if name in ('SIGINT', 'SIGTERM'):
            stop.append(getattr(signal, name))
    stop.append(signal.SIGTERM)


def limit_time_left(limit=EXIT_LIMIT_S):
    """From now on the process may run at most ``limit`` [s] more (for the rclpy / DDS
    teardown and the exit-time clean-up once its work is done): then SIGALRM's default action
    ends it, which works inside C++ destructors and while a C call holds the GIL, where no
    Python watchdog runs."""
    signal.signal(signal.SIGALRM, signal.SIG_DFL)
    signal.setitimer(signal.ITIMER_REAL, limit)


def _exit_now(code):
    """End the process with ``code`` at once (no exit-time clean-up), output flushed."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _await_acknowledged(nodes):
    """Before nodes go: wait (at most ACK_WAIT_S for all) until every live reader acknowledged
    every message, so that none is lost with the nodes' writers; warn about those that did
    not."""
    deadline = time.monotonic() + ACK_WAIT_S
    for node in nodes:
        unacknowledged = [publisher.topic_name for publisher in node.publishers
                          if not publisher.wait_for_all_acked(
                              Duration(seconds=max(0.0, deadline - time.monotonic())))]
        if unacknowledged:
            node.get_logger().warning(f'{", ".join(unacknowledged)} not acknowledged by '
                                      f'every reader within {ACK_WAIT_S} s (a reader stopped '
                                      'at the same time, or died)')


def _tear_down(nodes, name, code):
    """Destroy the nodes, shut rclpy down and free the DDS participant, in that order and
    while the interpreter still runs; exit ``code`` after TEARDOWN_LIMIT_S should it hang
    (DDS teardown can, rarely: ros2/rclpy#456, eProsima/Fast-DDS#235)."""
    watchdog = threading.Timer(TEARDOWN_LIMIT_S, _abandon_teardown, args=(name, code))
    watchdog.daemon = True
    watchdog.start()
    for node in nodes:
        node.destroy_node()
    gc.unfreeze()
    gc.collect()  # what cycles still hold of rclpy goes now, while the context lives
    rclpy.try_shutdown()
    rclpy.get_default_context().destroy()
    watchdog.cancel()


def _abandon_teardown(name, code):
    print(f'{name}: shutting down took more than {TEARDOWN_LIMIT_S} s (stuck in rclpy / DDS '
          f'teardown, stacks below); exiting with code {code} anyway', file=sys.stderr,
          flush=True)
    faulthandler.dump_traceback(all_threads=True)
    os._exit(code)  # not _exit_now: the stuck main thread may hold the stdout buffer's lock

