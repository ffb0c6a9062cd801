"""Bad input: every parameter of every node and of run_experiment.py.

Each bad value must end the process (exit 2) with one clear line that names the parameter,
the bad value and what is allowed, and leave no output behind; that it does so within 10 s
is a ``perf`` test. Nodes
are started directly (``python -m <module> --ros-args -p name:=value``, fast), the script
with its own arguments and with user parameter files (``--params FILE.yaml``). The cases
of one table run in parallel; every failing case is listed in the assertion. A node's
process is its own, its exit code and output its own, but all but one case of a table fork
from a process that has imported the node's module (:data:`FORK_SERVER`): the imports, about
half of a start-up, are paid once per table.
"""

import json
import re
import signal
import subprocess
import sys
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import yaml

from cndsc_core import registry, schema

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'scripts' / 'run_experiment.py'
#: A bad value ends its process within this long [s] (the perf tests hold it).
LIMIT_S = 10.0
#: At most this long [s] a case waits for its process, against a hang.
WAIT_S = 120.0
MODULES = {
    'plant': 'cndsc_plant.plant_node',
    'reference': 'cndsc_reference.reference_node',
    'dsc_pe': 'cndsc_controller.controller_node',
    'dsc_classic': 'cndsc_controller.controller_node',
    'recorder': 'cndsc_runtime.recorder_node',
}
#: The controller node runs the controller it is named after.
NODE_ARGS = {'dsc_pe': ['-r', '__node:=dsc_pe'], 'dsc_classic': ['-r', '__node:=dsc_classic']}
#: Words by which a message says what is allowed.
ALLOWED = re.compile(r'must|Min|Max|one of|known|allowed|expect|needs|choose|invalid choice'
                     r'|only|required|not a|exists|does not|is not|cannot|unknown')
#: What must never reach the user for a bad parameter: a traceback, rclpy's callback dump.
NOISE = re.compile(r'Traceback|\[FATAL\]|Error occurred at|^\s+File "')


def case(node, params, names, value, allowed=None):
    """A bad-parameter case: ``params`` (list of 'name:=value'), the line must contain one
    of ``names`` and ``value`` (and ``allowed`` or a word of :data:`ALLOWED`)."""
    names = (names,) if isinstance(names, str) else tuple(names)
    return {'node': node, 'params': params, 'names': names, 'value': value,
            'allowed': allowed}


def p(*assignments):
    return list(assignments)


PLANT = [
    case('plant', p('example:=4'), 'example', '4'),
    case('plant', p('external_controller:=maybe'), 'external_controller', 'maybe'),
    case('plant', p('example:=-1'), 'example', '-1'),
    case('plant', p('example:=one'), 'example', 'one'),
    case('plant', p('example:=0'), ('f', 'g'), 'example 0', 'needs'),
    case('plant', p("f:=['x1', 'x2', '0']"), 'f', 'example 1', 'example: 0'),
    case('plant', p('example:=0', "f:=['x1**', 'x2', '0']", "g:=['1', '1', '1']"),
         'f', 'x1**'),
    case('plant', p('example:=0', "f:=['x1', 'x3', '0']", "g:=['1', '1', '1']"),
         'f', 'x3'),
    case('plant', p('example:=0', "f:=['x1', 'x2', '0']", "g:=['1', '0', '1']"),
         'g', 'zero'),
    case('plant', p('example:=0', "f:=['x1', 'x2']", "g:=['1', '1', '1']"), ('f', 'g'), '2'),
    case('plant', p('x0:=[0.0, nan, 0.0]'), 'x0[1]', 'nan'),
    case('plant', p('x0:=[0.0, 0.0]'), 'x0', '2', 'needs 3'),
    case('plant', p('rate:=0.0'), 'rate', '0.0'),
    case('plant', p('rate:=nan'), 'rate', 'nan'),
    case('plant', p('rate:=inf'), 'rate', 'inf'),
    case('plant', p('rate:=3.0'), 'rate', '3.0'),
    case('plant', p('rate:=2000000.0'), 'rate', '2000000.0'),
    case('plant', p('rate:=fast'), 'rate', 'fast'),
    case('plant', p('duration:=0.0'), 'duration', '0.0'),
    case('plant', p('duration:=-1.0'), 'duration', '-1.0'),
    case('plant', p('duration:=nan'), 'duration', 'nan'),
    case('plant', p('substeps:=0'), 'substeps', '0'),
    case('plant', p('step_timeout:=0.0'), 'step_timeout', '0.0'),
    case('plant', p('step_timeout:=inf'), 'step_timeout', 'inf'),
    case('plant', p('start_timeout:=-1.0'), 'start_timeout', '-1.0'),
    case('plant', p('clock_period_steps:=0'), 'clock_period_steps', '0'),
    case('plant', p('wait_for_subscribers:=-1'), 'wait_for_subscribers', '-1'),
    case('plant', p('control_timeout_steps:=-1'), 'control_timeout_steps', '-1'),
    case('plant', p('realtime_priority:=100'), 'realtime_priority', '100'),
    case('plant', p('graph_roles:=[plant, bogus]'), 'graph_roles', 'bogus'),
    case('plant', p('mode:=fast'), 'mode', 'fast', 'one of'),
    case('plant', p('executor:=threads'), 'executor', 'threads', 'one of'),
    case('plant', p('gain:=1.0'), 'gain', 'gain', 'known'),
    case('plant', p('g_factor:=[1.0, 0.0, 1.0]'), 'g_factor[1]', '0.0', 'nonzero'),
    case('plant', p('noise_std:=[-0.1]'), 'noise_std[0]', '-0.1', 'must be >= 0'),
    case('plant', p("input_disturbance:=['square:amplitude=1']"), 'input_disturbance',
         'square', 'known'),
    case('plant', p('delay_steps:=-1'), 'delay_steps', '-1'),
    case('plant', p('control_delay_steps:=-2'), 'control_delay_steps', '-2'),
    case('plant', p('drop_prob:=1.0'), 'drop_prob', '1.0', 'must be in [0, 1)'),
    case('plant', p('control_drop_prob:=-0.5'), 'control_drop_prob', '-0.5'),
    case('plant', p('seed:=-1'), 'seed', '-1'),
    case('plant', p('u_max:=-1.0'), 'u_max', '-1.0'),
    case('plant', p('u_rate_max:=-2.0'), 'u_rate_max', '-2.0'),
    case('plant', p('actuator_lag:=-0.1'), 'actuator_lag', '-0.1'),
    case('plant', p("state_bounds:=['x1=1:-1']"), 'state_bounds', 'x1=1:-1', 'LOW must be'),
    case('plant', p('stop_on_violation:=maybe'), 'stop_on_violation', 'maybe'),
    case('plant', p("controllers:=['dsc_pe']"), 'controllers', 'dsc_pe', 'NAME=ROLE'),
    case('plant', p('transfer:=cold'), 'transfer', 'cold', 'none, warm or blend'),
    case('plant', p("switches:=['0.5=dsc_pe']"), 'switches', '0.5=dsc_pe', 'two or more'),
    case('plant', p('example:=1.5'), 'example', '1.5', 'must be an integer'),
    case('plant', p("x0:=['a']"), 'x0[0]', 'a', 'must be a number'),
    case('plant', p('wildcard_parameters:=[1, 2]'), 'wildcard_parameters[0]', '1',
         'must be a string'),
    case('plant', p('wildcard_parameters:=3'), 'wildcard_parameters', '3', 'must be a list'),
]

REFERENCE = [
    case('reference', p('kind:=square'), 'kind', 'square', 'one of'),
    case('reference', p('amplitude:=nan'), 'amplitude', 'nan'),
    case('reference', p('amplitude:=inf'), 'amplitude', 'inf'),
    case('reference', p('frequency:=0.0'), 'frequency', '0.0', 'must be > 0'),
    case('reference', p('frequency:=-1.0'), 'frequency', '-1.0', 'must be > 0'),
    case('reference', p('phase:=nan'), 'phase', 'nan'),
    case('reference', p('offset:=-inf'), 'offset', 'inf'),
    case('reference', p('kind:=sum_of_sines', 'amplitudes:=[1.0, nan]'), 'amplitudes[1]',
         'nan'),
    case('reference', p('kind:=sum_of_sines', 'frequencies:=[1.0, -2.0]'), 'frequencies[1]',
         '-2.0', 'must be > 0'),
    case('reference', p('kind:=sum_of_sines', 'phases:=[inf, 0.0]'), 'phases[0]', 'inf'),
    case('reference', p('kind:=sum_of_sines', 'amplitudes:=[1.0]'),
         ('amplitudes', 'frequencies'), '1', 'needs'),
    case('reference', p('kind:=filtered_step', 'step_time:=-1.0'), 'step_time', '-1.0'),
    case('reference', p('kind:=filtered_step', 'bandwidth:=0.0'), 'bandwidth', '0.0',
         'must be > 0'),
    case('reference', p('amplitudes:=[1.0, 2.0]'), 'amplitudes', 'sine', 'not a parameter'),
    case('reference', p('rate:=0.0'), 'rate', '0.0'),
    case('reference', p('rate:=3.0'), 'rate', '3.0'),
    case('reference', p('duration:=0.0'), 'duration', '0.0'),
    case('reference', p('clock_period_steps:=0'), 'clock_period_steps', '0'),
    case('reference', p('realtime_priority:=-1'), 'realtime_priority', '-1'),
    case('reference', p('graph_roles:=[reference, bogus]'), 'graph_roles', 'bogus'),
    case('reference', p('wildcard_parameters:=[1.5]'), 'wildcard_parameters[0]', '1.5',
         'must be a string'),
    case('reference', p('mode:=fast'), 'mode', 'fast', 'one of'),
    case('reference', p('executor:=threads'), 'executor', 'threads', 'one of'),
    case('reference', p('gain:=1.0'), 'gain', 'gain', 'known'),
    case('reference', p('wildcard_parameters:=[true]'), 'wildcard_parameters[0]', 'True',
         'must be a string'),
]


def controller_cases(node):
    cases = [
        case(node, p('k:=[20.0, -1.0, 20.0]'), 'k[1]', '-1.0', 'must be > 0'),
        case(node, p('k:=[0.0, 20.0, 20.0]'), 'k[0]', '0.0', 'must be > 0'),
        case(node, p('k:=[20.0, nan, 20.0]'), 'k[1]', 'nan'),
        case(node, p('k:=[20.0, 20.0, inf]'), 'k[2]', 'inf'),
        case(node, p('k:=[20.0, 20.0]'), 'k', '2', 'needs 3'),
        case(node, p('gamma:=[10.0, 0.0, 10.0]'), 'gamma[1]', '0.0', 'must be > 0'),
        case(node, p('delta:=[-0.001, 0.001, 0.001]'), 'delta[0]', '-0.001', 'must be > 0'),
        case(node, p('alpha:=[0.0, 0.005]'), 'alpha[0]', '0.0', 'must be > 0'),
        case(node, p('alpha:=[0.005, -0.005]'), 'alpha[1]', '-0.005', 'must be > 0'),
        case(node, p('alpha:=[nan, 0.005]'), 'alpha[0]', 'nan'),
        case(node, p('alpha:=[0.005, 0.005, 0.005]'), 'alpha', '3', 'needs 2'),
        case(node, p('grid_counts:=[21, 7, 7]'), 'grid_counts', '3', 'needs 6'),
        case(node, p('grid_counts:=[0, 7, 7, 7, 7, 3]'), 'grid_counts[0]', '0'),
        case(node, p('grid_lower:=[-1.0, -3.0]'), 'grid_lower', '-3.0', 'needs 3'),
        case(node, p('grid_upper:=[1.0, nan, 5.0]'), 'grid_upper[1]', 'nan'),
        case(node, p('grid_lower:=[1.0, 3.0, 5.0]', 'grid_upper:=[-1.0, -3.0, -5.0]'),
             ('grid_lower', 'grid_upper'), '1.0', 'must'),
        case(node, p('sigma_scale:=0.0'), 'sigma_scale', '0.0', 'must be > 0'),
        case(node, p('example:=4'), 'example', '4'),
        case(node, p('example:=0'), 'g', 'example 0', 'needs'),
        case(node, p("g:=['1', '1', '1']"), 'g', 'example 1', 'example: 0'),
        case(node, p('example:=0', "g:=['1', '0', '1']"), 'g', 'zero'),
        case(node, p('rate:=0.0'), 'rate', '0.0'),
        case(node, p('rate:=3.0'), 'rate', '3.0'),
        # dt too large for the command filters: dt must be <= 0.5 * min(alpha), checked
        # when the node starts (not at its first step, after the whole graph came up).
        case(node, p('rate:=100.0'), ('rate', 'alpha'), '100', 'alpha'),
        case(node, p('alpha:=[0.001, 0.001]'), ('rate', 'alpha'), '0.001', 'alpha'),
        case(node, p('step_timeout:=0.0'), 'step_timeout', '0.0'),
        case(node, p(f"controllers:=['{node}=boss', 'b=shadow']"), 'controllers', 'boss',
             'roles are'),
        case(node, p('transfer:=blend:0'), 'transfer', 'blend:0', 'T > 0'),
        case(node, p('mode:=fast'), 'mode', 'fast', 'one of'),
        case(node, p('inject_delay_s:=-0.1'), 'inject_delay_s', '-0.1'),
        case(node, p('state_drops:=3'), 'state_drops', '3', 'must be a boolean'),
        case(node, p('inject_delay_s:=nan'), 'inject_delay_s', 'nan'),
        case(node, p('graph_roles:=[controller, bogus]'), 'graph_roles', 'bogus'),
        case(node, p('executor:=threads'), 'executor', 'threads', 'one of'),
        case(node, p('realtime_priority:=100'), 'realtime_priority', '100'),
        case(node, p('gain:=1.0'), 'gain', 'gain', 'known'),
        case(node, p('controller:=no_such_law'), 'controller', 'no_such_law', 'not a'),
        case(node, p('controller:=missing.py:Law'), 'controller', 'missing.py', 'no such'),
        case(node, p('order:=2'), ('example', 'order'), 'n = 2', 'known gains'),
        case(node, p('order:=-1'), 'order', '-1'),
        case(node, p('wildcard_parameters:=[1.5]'), 'wildcard_parameters[0]', '1.5',
             'must be a string'),
    ]
    if node == 'dsc_classic':
        # Same node shell as DSC-PE (controller_node.py): a sample of the table, plus the
        # parameters DSC-CLASSIC does not have.
        keep = ('k:=[20.0, -1.0, 20.0]', 'alpha:=[0.0, 0.005]', 'grid_counts:=[21, 7, 7]',
                'rate:=100.0', 'rate:=3.0', 'example:=0', 'mode:=fast', 'gain:=1.0')
        cases = [c for c in cases if c['params'][0] in keep]
    if node == 'dsc_pe':
        cases += [case(node, p('beta:=[5.0, 0.0, 5.0]'), 'beta[1]', '0.0', 'must be > 0'),
                  case(node, p('gamma_z:=[1.0, 1.0, -1.0]'), 'gamma_z[2]', '-1.0',
                       'must be > 0')]
    else:
        cases += [case(node, p('beta:=[5.0, 5.0, 5.0]'), 'beta', 'beta', 'known'),
                  case(node, p('gamma_z:=[1.0, 1.0, 1.0]'), 'gamma_z', 'gamma_z', 'known')]
    return cases


def recorder_cases(tmp):
    bag = str(tmp / 'bag')
    existing = tmp / 'existing'
    existing.mkdir()
    return [
        case('recorder', p(), 'output', 'output', 'required'),
        case('recorder', p(f'output:={tmp}/missing/bag'), 'output', 'missing', 'does not'),
        case('recorder', p(f'output:={existing}'), 'output', str(existing), 'exists'),
        case('recorder', p(f'output:={bag}', 'topics:=[/plant/state, /bogus]'), 'topics',
             '/bogus', 'not in the topic table'),
        case('recorder', p(f'output:={bag}', 'graph_roles:=[recorder, bogus]'), 'graph_roles',
             'bogus'),
        case('recorder', p(f'output:={bag}', 'executor:=threads'), 'executor', 'threads',
             'one of'),
        case('recorder', p(f'output:={bag}', 'realtime_priority:=100'), 'realtime_priority',
             '100'),
        case('recorder', p(f'output:={bag}', 'gain:=1.0'), 'gain', 'gain', 'known'),
        case('recorder', p(f'output:={bag}', 'wildcard_parameters:=[7]'),
             'wildcard_parameters[0]', '7', 'must be a string'),
        case('recorder', p(f'output:={bag}', 'wildcard_parameters:=true'),
             'wildcard_parameters', 'True', 'must be a list'),
        case('recorder', p(f'output:={bag}', 'live_port:=70000'), 'live_port', '70000'),
        case('recorder', p(f'output:={bag}', 'live_port:=8765', 'live_host:=256.1.1.1'),
             'live_host', '256.1.1.1', 'not an address'),
        case('recorder', p(f'output:={bag}', 'live_rate:=0.0'), 'live_rate', '0.0'),
        case('recorder', p(f'output:={bag}', 'live_wait:=maybe'), 'live_wait', 'maybe'),
        case('recorder', p(f'output:={bag}', 'external_controller:=maybe'),
             'external_controller', 'maybe'),
        case('recorder', p(f'output:={bag}', 'live_wait:=true'), 'live_wait', 'live_port',
             'needs'),
    ]


# --------------------------------------------------------------------------- checking


def message_problems(stderr, names, value, allowed, max_lines):
    """What is wrong with the error output of a bad-parameter exit (empty list: fine)."""
    lines = [line for line in stderr.splitlines() if line.strip()
             and not line.startswith('step ')]  # progress lines of the orchestrator
    problems = []
    noise = [line for line in lines if NOISE.search(line)]
    if noise:
        problems.append(f'traceback / callback dump on stderr: {noise[0]!r}')
    if max_lines is not None and len(lines) > max_lines:
        problems.append(f'{len(lines)} lines on stderr (at most {max_lines})')
    clear = [line for line in lines if any(name in line for name in names)
             and value in line and (allowed in line if allowed else ALLOWED.search(line))]
    if not clear:
        problems.append(f'no line names {"/".join(names)}, the value {value!r} and what is '
                        f'allowed ({allowed or "must / Min / one of / ..."})')
    return problems


def node_arguments(item):
    """What follows ``python -m <module>`` for a case."""
    arguments = ['--ros-args', *NODE_ARGS.get(item['node'], [])]
    for assignment in item['params']:
        arguments += ['-p', assignment]
    return arguments


def case_problems(item, code, stderr):
    """What is wrong with a case's exit (empty list: fine)."""
    problems = []
    if code != 2:
        problems.append(f'exit code {code}, expected 2')
    problems += message_problems(stderr, item['names'], item['value'],
                                 item['allowed'], max_lines=1)
    if problems:
        problems.append(f'stderr tail: {stderr.strip()[-400:]!r}')
    return problems


def run_node_case(item, env):
    command = [sys.executable, '-m', MODULES[item['node']], *node_arguments(item)]
    started = time.monotonic()
    with subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True, stdin=subprocess.DEVNULL) as child:
        try:
            _, stderr = child.communicate(timeout=WAIT_S)
        except subprocess.TimeoutExpired:  # ask for its stacks (run_node: SIGUSR1), then kill
            child.send_signal(signal.SIGUSR1)
            try:
                child.communicate(timeout=5.0)  # at most: it prints them and spins on
            except subprocess.TimeoutExpired:
                pass
            child.kill()
            _, stderr = child.communicate()
            return [f'still running after {WAIT_S} s; stderr: {stderr[-3000:]!r}'], WAIT_S, \
                stderr
    elapsed = time.monotonic() - started
    return case_problems(item, child.returncode, stderr), elapsed, stderr


#: ``python -m MODULE ARGUMENTS`` for each argument list of the JSON list on stdin, each in a
#: child forked from this process once it has imported what MODULE imports (the module
#: itself runs afresh in the child, as ``__main__``, and the child ends as that interpreter
#: would: SystemExit, atexit, the exit-time clean-up). At most argv[2] children at once, a
#: child's stdout and stderr in argv[3]/<index>.stdout and .stderr; one that outlives
#: argv[4] s prints its stacks (SIGUSR1) and is killed 5 s later. Prints [[exit code, s],
#: ...] in the cases' order.
FORK_SERVER = textwrap.dedent('''
    import importlib, json, os, runpy, signal, sys, time
    module, workers, logs, limit = sys.argv[1], int(sys.argv[2]), sys.argv[3], float(sys.argv[4])
    importlib.import_module(module)
    del sys.modules[module]
    pending = list(enumerate(json.load(sys.stdin)))
    results = [None] * len(pending)
    running = {}
    # A child's exit wakes the loop (SIGCHLD, blocked here and waited on); the bound only
    # paces the late-child checks.
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGCHLD})
    while pending or running:
        while pending and len(running) < workers:
            index, arguments = pending.pop(0)
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:
                signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGCHLD})
                os.dup2(os.open(os.devnull, os.O_RDONLY), 0)
                for fd, name in ((1, 'stdout'), (2, 'stderr')):
                    os.dup2(os.open(f'{logs}/{index}.{name}', os.O_WRONLY | os.O_CREAT), fd)
                sys.argv = [module, *arguments]
                runpy.run_module(module, run_name='__main__', alter_sys=True)
                sys.exit(0)
            running[pid] = [index, time.monotonic(), False]
        pid, status = os.waitpid(-1, os.WNOHANG)
        if pid:
            index, started, _ = running.pop(pid)
            results[index] = [os.waitstatus_to_exitcode(status), time.monotonic() - started]
            continue
        for pid, entry in running.items():
            late = time.monotonic() - entry[1] - limit
            if late > 0 and not entry[2]:
                os.kill(pid, signal.SIGUSR1)
                entry[2] = True
            elif late > 5.0:
                os.kill(pid, signal.SIGKILL)
        signal.sigtimedwait({signal.SIGCHLD}, 0.1)
    print(json.dumps(results))
''')


def run_forked(cases, env, workers, logs):
    """The cases (all of one node module) through :data:`FORK_SERVER`: (problems, seconds,
    stderr) of each."""
    logs.mkdir(parents=True, exist_ok=True)
    server = subprocess.run(
        [sys.executable, '-c', FORK_SERVER, MODULES[cases[0]['node']], str(workers),
         str(logs), str(WAIT_S)], input=json.dumps([node_arguments(c) for c in cases]),
        env=env, capture_output=True, text=True, timeout=len(cases) * (WAIT_S + 10))
    assert server.returncode == 0, server.stderr
    outcomes = []
    for index, (item, (code, elapsed)) in enumerate(zip(cases, json.loads(server.stdout),
                                                        strict=True)):
        stderr = (logs / f'{index}.stderr').read_text()
        problems = case_problems(item, code, stderr)
        if elapsed > WAIT_S:
            problems.insert(0, f'still running after {WAIT_S} s')
        outcomes.append((problems, elapsed, stderr))
    return outcomes


def run_table(cases, env, logs=None, workers=6):
    """Run every case; (the failures, the slowest case's seconds, each case's stderr).

    With ``logs`` (a directory for the children's output), the first case starts as
    ``python -m`` and the others fork from :data:`FORK_SERVER`; without, every case starts
    as ``python -m`` (the perf tests time whole start-ups)."""
    if logs is None:
        with ThreadPoolExecutor(workers) as pool:
            results = list(pool.map(lambda item: run_node_case(item, env), cases))
    else:
        results = [run_node_case(cases[0], env), *run_forked(cases[1:], env, workers, logs)]
    failures = [f'{item["node"]} {" ".join(item["params"])}: {"; ".join(problems)}'
                for item, (problems, _, _) in zip(cases, results) if problems]
    return (failures, max(elapsed for _, elapsed, _ in results),
            [stderr for _, _, stderr in results])


#: The node's answer to a parameter it does not declare: every name it declares.
KNOWN = re.compile(r'gain: unknown parameter of node \w+; known: (.*)$', re.MULTILINE)


def declared_parameters(cases, stderrs):
    """Every parameter the node of ``cases`` declares, as it lists them itself when refusing
    the unknown parameter 'gain' (one of the cases): the real declarations, whichever table
    or call made them."""
    answer = next(stderr for item, stderr in zip(cases, stderrs)
                  if any(a.startswith('gain:=') for a in item['params']))
    found = KNOWN.search(answer)
    assert found, f'no list of known parameters in: {answer!r}'
    return set(found.group(1).split(', '))


def uncovered(cases, stderrs):
    """The declared parameters that no case of the table gives a bad value."""
    touched = {a.split(':=')[0] for c in cases for a in c['params']}
    return sorted(declared_parameters(cases, stderrs) - touched)


@pytest.mark.graph
@pytest.mark.parametrize('node', ['plant', 'reference', 'dsc_pe', 'dsc_classic'])
def test_node_rejects_bad_parameters(node, ros_env, tmp_path):
    """Every case fails as it should, and (but for DSC-CLASSIC's sample of the controller
    table) every parameter the node declares has a case."""
    cases = {'plant': PLANT, 'reference': REFERENCE}.get(node) or controller_cases(node)
    failures, _, stderrs = run_table(cases, ros_env, tmp_path / 'logs')
    assert not failures, f'{len(failures)} of {len(cases)} cases:\n' + '\n'.join(failures)
    if node != 'dsc_classic':
        missing = uncovered(cases, stderrs)
        assert not missing, f'{node}: parameters without a bad-value case: {missing}'


@pytest.mark.graph
def test_recorder_rejects_bad_parameters(ros_env, tmp_path):
    cases = recorder_cases(tmp_path)
    failures, _, stderrs = run_table(cases, ros_env, tmp_path / 'logs')
    assert not failures, f'{len(failures)} of {len(cases)} cases:\n' + '\n'.join(failures)
    assert not (tmp_path / 'bag').exists(), 'a recorder with a bad parameter created its bag'
    assert not (tmp_path / 'missing').exists()
    missing = uncovered(cases, stderrs)
    assert not missing, f'recorder: parameters without a bad-value case: {missing}'


def test_every_declared_parameter_has_a_bad_case(tmp_path):
    """The tables above cover every parameter the nodes declare (read from the schema)."""
    declared = {node: set(schema.node_table(node)) for node in ('plant', 'reference',
                                                                 'recorder')}
    # the controller node's own, and the law's parameters as the registry declares them
    declared['dsc_pe'] = set(schema.node_table(
        'controller', registry.resolve('dsc_pe').parameters))
    covered = {'plant': PLANT, 'reference': REFERENCE, 'dsc_pe': controller_cases('dsc_pe'),
               'recorder': recorder_cases(tmp_path)}
    uncovered = []
    for node, cases in covered.items():
        touched = {a.split(':=')[0] for c in cases for a in c['params']} | {
            name for c in cases if not c['params'] for name in c['names']}  # 'required'
        uncovered += [f'{node}.{name}' for name in sorted(declared[node] - touched)]
    assert not uncovered, f'parameters without a bad-value case: {", ".join(uncovered)}'


def test_the_coverage_guard_sees_a_parameter_without_a_case():
    """The guard reads the node's own list: a declared name no case touches is reported."""
    cases = [case('plant', p('gain:=1.0'), 'gain', 'gain', 'known'),
             case('plant', p('rate:=0.0'), 'rate', '0.0')]
    answer = ('[ERROR] [1.0] [PlantNode]: bad parameter: gain: unknown parameter of node '
              'plant; known: duration, rate, wildcard_parameters\n')
    assert uncovered(cases, [answer, '']) == ['duration', 'wildcard_parameters']


@pytest.mark.graph
@pytest.mark.perf
@pytest.mark.parametrize('node', ['plant', 'recorder'])
def test_a_bad_parameter_ends_the_node_within_the_limit(node, ros_env, tmp_path):
    cases = PLANT if node == 'plant' else recorder_cases(tmp_path)
    failures, slowest, _ = run_table(cases, ros_env)
    assert not failures, failures
    assert slowest < LIMIT_S, slowest


# --------------------------------------------------------------------------- the script


def params_file(tmp, name, content):
    path = tmp / f'{name}.yaml'
    path.write_text(content if isinstance(content, str) else yaml.safe_dump(content))
    return path


def section(node, **values):
    return {node: {'ros__parameters': values}}


def script_cases(tmp):
    """(label, extra arguments, names, value, allowed, controller)."""
    files = {
        'missing': tmp / 'no_such_file.yaml',
        'directory': tmp,                         # unreadable as a file (root reads 000 files)
        'malformed': params_file(tmp, 'malformed', 'plant:\n  ros__parameters: [x0: 1\n'),
        'flat': params_file(tmp, 'flat', {'plant': {'x0': [0.0, 0.0, 0.0]}}),
        'not_mapping': params_file(tmp, 'not_mapping', '- 1\n- 2\n'),
        'unknown_node': params_file(tmp, 'unknown_node', section('plantt', x0=[0.1, 0.0, 0.0])),
        'plant_x0': params_file(tmp, 'plant_x0', section('plant', x0=[0.0, float('nan'), 0.0])),
        'plant_substeps': params_file(tmp, 'plant_substeps', section('plant', substeps=0)),
        'plant_unknown': params_file(tmp, 'plant_unknown', section('plant', gain=2.0)),
        'plant_f': params_file(tmp, 'plant_f', section('plant', example=0,
                                                       f=['x1**', 'x2', '0'],
                                                       g=['1', '1', '1'])),
        'reference_kind': params_file(tmp, 'reference_kind', section('reference',
                                                                     kind='square')),
        'reference_freq': params_file(tmp, 'reference_freq', section('reference',
                                                                     frequency=-1.0)),
        'pe_k': params_file(tmp, 'pe_k', section('dsc_pe', k=[20.0, -1.0, 20.0])),
        'pe_alpha_dt': params_file(tmp, 'pe_alpha_dt', section('dsc_pe', alpha=[0.001, 0.001])),
        'pe_grid': params_file(tmp, 'pe_grid', section('dsc_pe', grid_counts=[21, 7, 7])),
        'classic_beta': params_file(tmp, 'classic_beta', section('dsc_classic',
                                                                 beta=[5.0, 5.0, 5.0])),
        'classic_alpha': params_file(tmp, 'classic_alpha', section('dsc_classic',
                                                                   alpha=[0.0, 0.005])),
        'recorder_topics': params_file(tmp, 'recorder_topics', section('recorder',
                                                                       topics=['/bogus'])),
        'recorder_unknown': params_file(tmp, 'recorder_unknown', section('recorder',
                                                                         compression='zstd')),
        'run_level': params_file(tmp, 'run_level', section('plant', rate=500.0)),
    }
    pe, classic = 'dsc_pe', 'dsc_classic'
    cases = [
        ('example', ['--example', '4'], '--example', '4', None, pe),
        ('controller', ['--controller', 'pid'], '--controller', 'pid', None, None),
        ('duration 0', ['--duration', '0'], '--duration', '0', None, pe),
        ('duration -1', ['--duration', '-1'], '--duration', '-1', None, pe),
        ('duration nan', ['--duration', 'nan'], '--duration', 'nan', None, pe),
        ('duration steps', ['--duration', '0.0005'], '--duration', '0.0005', 'whole', pe),
        ('rate 0', ['--rate', '0'], '--rate', '0', None, pe),
        ('rate nan', ['--rate', 'nan'], '--rate', 'nan', None, pe),
        ('rate 3', ['--rate', '3'], '--rate', '3', None, pe),
        ('rate 100 vs alpha', ['--rate', '100'], ('rate', 'alpha'), '100', 'alpha', pe),
        ('mode', ['--mode', 'fast'], '--mode', 'fast', None, pe),
        ('reference', ['--reference', 'square'], '--reference', 'square', None, pe),
        ('domain id', ['--domain-id', '999'], '--domain-id', '999', None, pe),
        ('step timeout', ['--step-timeout', '0'], '--step-timeout', '0', None, pe),
        ('step timeout nan', ['--step-timeout', 'nan'], 'step', 'nan', None, pe),
        ('clock period 0', ['--clock-period-steps', '0'], '--clock-period-steps', '0', None,
         pe),
        ('outside subscribers', ['--wait-for-subscribers', '1001'], '--wait-for-subscribers',
         '1001', None, pe),
        ('priority 100', ['--realtime-priority', '100'], '--realtime-priority', '100', None,
         pe),
        ('live port', ['--live', '70000'], '--live', '70000', None, pe),
        ('live rate', ['--live', '8765', '--live-rate', '0'], '--live-rate', '0', None, pe),
    ]
    yaml_cases = [
        ('missing', '--params', str(files['missing']), 'cannot read', pe),
        ('directory', '--params', str(files['directory']), 'cannot read', pe),
        ('malformed', '--params', 'line', 'not valid YAML', pe),
        ('flat', '--params', 'plant', 'ros__parameters', pe),
        ('not_mapping', '--params', str(files['not_mapping']), 'expected', pe),
        ('unknown_node', 'plantt', 'plantt', None, pe),
        ('plant_x0', 'x0[1]', 'nan', None, pe),
        ('plant_substeps', 'substeps', '0', None, pe),
        ('plant_unknown', 'gain', 'gain', 'known', pe),
        ('plant_f', 'f', 'x1**', None, pe),
        ('reference_kind', 'kind', 'square', 'one of', pe),
        ('reference_freq', 'frequency', '-1.0', None, pe),
        ('pe_k', 'k[1]', '-1.0', 'must be > 0', pe),
        ('pe_alpha_dt', ('rate', 'alpha'), '0.001', 'alpha', pe),
        ('pe_grid', 'grid_counts', '3', 'needs 6', pe),
        ('classic_beta', 'beta', 'beta', 'known', classic),
        ('classic_alpha', 'alpha[0]', '0.0', 'must be > 0', classic),
        ('recorder_topics', 'topics', 'recorder.topics', 'set by the run', pe),
        ('recorder_unknown', 'compression', 'compression', 'known', pe),
        ('run_level', 'plant.rate', 'plant.rate', 'use --rate', pe),
    ]
    for label, names, value, allowed, controller in yaml_cases:
        cases.append((f'--params {label}', ['--params', str(files[label])], names, value,
                      allowed, controller))
    return cases


def run_script_case(tmp, index, label, extra, names, value, allowed, controller, env):
    out = tmp / f'out{index}'
    arguments = {'--example': '1', '--controller': controller or 'dsc_pe',
                 '--duration': '0.5', '--out': str(out)}
    for flag in list(arguments):
        if flag in extra:
            del arguments[flag]
    command = [sys.executable, str(SCRIPT)] + [a for kv in arguments.items() for a in kv]
    command += extra
    try:
        result = subprocess.run(command, env=env, capture_output=True, text=True,
                                timeout=WAIT_S, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return [f'{label}: still running after {WAIT_S} s']
    problems = []
    if result.returncode != 2:
        problems.append(f'exit code {result.returncode}, expected 2')
    names = (names,) if isinstance(names, str) else names
    problems += message_problems(result.stderr, names, value, allowed,
                                 max_lines=None if result.stderr.startswith('usage:') else 2)
    if out.exists():
        problems.append(f'output directory {out.name} left behind: '
                        f'{sorted(p.name for p in out.iterdir())}')
    if problems:
        problems.append(f'stderr tail: {result.stderr.strip()[-500:]!r}')
    return [f'{label}: {"; ".join(problems)}'] if problems else []


@pytest.mark.graph
def test_run_experiment_rejects_bad_arguments_and_parameter_files(ros_env, tmp_path):
    """run_experiment.py: every argument and a bad value in each node section of a user
    parameter file; also malformed, unreadable and misstructured files and unknown node
    sections. Each runs its own orchestrator (which leases its own ROS domain)."""
    cases = script_cases(tmp_path)
    with ThreadPoolExecutor(3) as pool:
        results = list(pool.map(lambda item: run_script_case(tmp_path, item[0], *item[1],
                                                             env=ros_env),
                                enumerate(cases)))
    failures = [line for lines in results for line in lines]
    assert not failures, f'{len(failures)} of {len(cases)} cases:\n' + '\n'.join(failures)
