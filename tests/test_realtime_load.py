"""Real time on a loaded machine: the run degrades (skips, holds, or is stopped by the
watchdog with its line) and never diverges; the watchdog stops a frozen controller.

These start real node graphs over DDS. They assert what happened, never how fast.
"""

import contextlib
import json
import os
import signal
import time

import numpy as np
import pytest
from cndsc_bench.load_harness import Load
from test_faults import Experiment, alive

from cndsc_analysis.bag import read_run
from cndsc_core.timebase import period_ns
from cndsc_runtime.messaging import DATA_QOS
from cndsc_tools.experiment import ExperimentSpec, fifo_refused
from cndsc_tools.orchestration import run_experiment
from cndsc_tools.supervision import ExperimentError

pytestmark = pytest.mark.graph

RATE_HZ = 500.0
DURATION_S = 3.0
STEPS = int(RATE_HZ * DURATION_S)
#: The watchdog at 500 Hz that docs/graph.md advises (10 ms).
WATCHDOG_STEPS = 5


def assert_realtime_bag(bag, rate_hz=RATE_HZ):
    """The bag opens; each stream's stamps rise on the step grid of ``rate_hz`` (real time
    skips steps) and its values are finite. Returns the run."""
    run = read_run(bag)
    for name in ('state', 'truth', 'control', 'diagnostics'):
        stream = getattr(run, name)
        assert len(stream) > 0, name
        assert np.all(np.diff(stream.stamp_ns) > 0), f'{stream.topic} stamps do not rise'
        assert np.all(stream.stamp_ns % period_ns(rate_hz) == 0), stream.topic
        for values in (stream.position, stream.velocity, stream.effort):
            assert np.all(np.isfinite(values)), f'{stream.topic} holds non-finite values'
    return run


def assert_ended_by_load(fault):
    """A real-time run that a loaded machine ended early: the watchdog stopped it, or it
    diverged inside the few periods of grace a take-over by the fallback has, unwatched
    (docs/graph.md), as the plant's line says. Any other divergence fails."""
    assert fault['kind'] == 'stale_control' or (
        fault['kind'] == 'divergence'
        and '(in the grace after a take-over, unwatched until step ' in fault['message']), \
        fault


@pytest.mark.parametrize('composed', [False, True], ids=['separate', 'composed'])
def test_realtime_beside_two_busy_loops_completes_or_is_stopped_never_diverges_watched(
        composed, ros_env, tmp_path):
    # 5 periods at 500 Hz (10 ms), as docs/graph.md advises: example 1 diverges under a
    # constant delay from 20 ms at 500 Hz, so a load ends a watched run by the watchdog.
    out = tmp_path / 'run'
    spec = ExperimentSpec(example=1, controller='dsc_pe', duration=DURATION_S, rate=RATE_HZ,
                          mode='realtime', out=out, composed=composed,
                          control_timeout_steps=WATCHDOG_STEPS)
    with Load('busy2'), open(os.devnull, 'w') as quiet:
        try:
            summary = run_experiment(spec, progress=quiet)
        except ExperimentError as error:
            summary = json.loads((out / 'summary.json').read_text())
            assert summary['status'] == 'failed' and error.exit_code == 1
            fault = summary['fault']
            assert_ended_by_load(fault)
            assert fault['node'] == 'plant'
            if fault['kind'] == 'stale_control':
                assert 'stale control: step ' in fault['message']
                assert f'control_timeout_steps = {WATCHDOG_STEPS}' in fault['message']
                assert f"last fresh step {summary['last_fresh_step']} " in fault['message']
            # The statistics so far, as a complete run has them.
            assert 0 <= summary['fresh_control_ratio'] < 1
            assert_realtime_bag(out / 'bag')
            return
    assert summary['steps'] == STEPS
    # The plant applied a control at every step; fresh and stale add up to them.
    assert summary['stale_steps'] == round((1 - summary['fresh_control_ratio']) * STEPS)
    # The controller answered or skipped (held) every step up to the last it answered.
    last = summary['controller_last_answered_step']
    assert 0 < last <= STEPS
    assert summary['controller_answered_steps'] + summary['controller_held_steps'] == last + 1
    assert summary['controller_answered_steps'] == summary['topics']['/control']['published']
    if not fifo_refused(80):  # every thread of the critical path, DDS's included
        for name in ('composed',) if composed else ('plant', 'reference', 'dsc_pe'):
            assert list(summary['scheduling'][name]['threads']) == ['SCHED_FIFO 80'], \
                summary['scheduling']


@contextlib.contextmanager
def node_stopped(experiment, name, ended=False):
    """SIGSTOP node ``name`` once the run's bag has its first MCAP chunk (the loop runs);
    afterwards SIGCONT it if alive, and kill what still runs of the experiment (by pid).
    With ``ended``, a run that ends before that chunk yields None and stops nothing."""
    pid = None
    try:
        pid = experiment.find_children()[name]
        if experiment.wait_for_bag(1 << 20, ended=ended) is None:
            pid = None  # the run ended before (the caller accepts it): nothing to stop
        else:
            os.kill(pid, signal.SIGSTOP)
        yield pid
    finally:
        if pid is not None and alive(pid):
            os.kill(pid, signal.SIGCONT)
        if experiment.process.poll() is None:
            experiment.kill_everything()


def test_the_watchdog_stops_a_run_whose_controller_is_frozen(ros_env, tmp_path):
    # The watchdog at 5 periods (10 ms): a frozen controller exceeds it. A loaded machine's
    # late controls may exceed it before the freeze; that stop is the same watchdog's, and
    # a larger limit would let the load diverge the plant first (example 1 diverges under a
    # constant delay from 20 ms at 500 Hz). The watchdog watches from step 0: a divergence
    # fails (assert_ended_by_load).
    out = tmp_path / 'frozen'
    experiment = Experiment(out, ros_env, '--mode', 'realtime', '--rate', str(RATE_HZ),
                            '--control-timeout-steps', str(WATCHDOG_STEPS), duration=60.0)
    with node_stopped(experiment, 'dsc_pe', ended=True):
        code = experiment.wait(600)
    stderr = experiment.stderr()
    assert code == 1, stderr
    summary = json.loads((out / 'summary.json').read_text())
    fault = summary['fault']
    assert summary['status'] == 'failed', stderr
    assert_ended_by_load(fault)
    assert fault['node'] == 'plant'
    if fault['kind'] == 'stale_control':
        assert fault['message'].endswith('; /control from dsc_pe'), fault['message']
        assert (f'periods old > control_timeout_steps = {WATCHDOG_STEPS}; last fresh step '
                in fault['message'])
        assert 'stale control: step ' in stderr and '/control from dsc_pe' in stderr
        assert f"last fresh step {summary['last_fresh_step']} " in fault['message']
        assert 0 < summary['fresh_control_ratio'] < 1
    run = assert_realtime_bag(out / 'bag')
    assert len(run.state) < 60 * RATE_HZ  # stopped, not run to its end


def test_a_bad_control_timeout_is_refused_naming_the_option(tmp_path):
    spec = ExperimentSpec(example=1, controller='dsc_pe', duration=1.0, mode='realtime',
                          out=tmp_path / 'bad', control_timeout_steps=-1)
    with pytest.raises(ExperimentError) as error:
        spec.check()
    assert error.value.exit_code == 2
    assert str(error.value) == ('--control-timeout-steps: must be a whole number from 0 (no '
                                'watchdog) to 1000000 (got -1)')
    assert not (tmp_path / 'bad').exists()


@pytest.mark.perf
def test_a_recorder_left_behind_is_a_counted_loss(ros_env, tmp_path):
    """Long (tens of seconds; the bench tier): the recorder is SIGSTOPped for more steps than
    the topics' KEEP_LAST history holds; the run ends with exit 1 and the counted loss."""
    out = tmp_path / 'behind'
    experiment = Experiment(out, ros_env, duration=60.0)
    with node_stopped(experiment, 'recorder') as recorder:
        wait_for_step(experiment, DATA_QOS.depth + 5000)  # the history has rolled over
        os.kill(recorder, signal.SIGCONT)
        code = experiment.wait(300)
    stderr = experiment.stderr()
    assert code == 1, stderr
    assert 'recorded counts differ from published counts on ' in stderr
    summary = json.loads((out / 'summary.json').read_text())
    for name, counts in summary['topics'].items():
        assert counts['published'] == 60001, (name, counts)
        assert counts['recorded'] < counts['published'], (name, counts)


def wait_for_step(experiment, step, timeout=600.0):
    """Block until the orchestrator's progress line reports ``step`` (its stderr)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert experiment.process.poll() is None, f'the run ended: {experiment.stderr()}'
        lines = experiment.stderr().replace('\r', '\n').split('\n')
        reached = [int(line.split()[1].split('/')[0]) for line in lines
                   if line.startswith('step ') and '/' in line.split()[1]]
        if reached and reached[-1] >= step:
            return reached[-1]
        time.sleep(0.2)  # polls the file for the event; not a synchronisation by itself
    raise AssertionError(f'step {step} not reached in {timeout} s: {experiment.stderr()}')
