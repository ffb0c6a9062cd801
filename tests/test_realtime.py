"""Real-time mode: the statistics on synthetic timings, and a real run with injected delay."""

import json
from pathlib import Path

import numpy as np
import pytest
from test_realtime_load import assert_ended_by_load

from cndsc_core import topics
from cndsc_plant.timing import RealtimeStats
from cndsc_tools.experiment import REALTIME_PRIORITY, ExperimentSpec, fifo_refused
from cndsc_tools.orchestration import run_experiment
from cndsc_tools.supervision import ExperimentError


def test_statistics_on_synthetic_timing():
    # 100 steps of 1 ms: even steps answered after 300 µs (fresh), odd after 1500 µs, i.e.
    # after the next tick, so step k is integrated with the control of step k - 1 (stale).
    stats = RealtimeStats(0.001)
    newest = None
    for k in range(100):
        tick = k * 0.001 + (0.0001 if k % 10 == 5 else 0.0)  # every 10th tick 100 µs late
        stats.tick(tick)
        stats.state_published(k, tick)
        if k % 2 == 0:
            stats.control_received(k, tick + 0.0003)
            newest = k
        stats.step_applied(k, newest)
        if k % 2 == 1:
            stats.control_received(k, tick + 0.0015)
            newest = k
    summary = stats.summary()
    assert summary['steps'] == 100
    assert summary['fresh_control_ratio'] == pytest.approx(0.5)
    assert summary['stale_steps'] == 50
    assert summary['latency_p50_us'] == pytest.approx(np.percentile([300] * 50 + [1500] * 50,
                                                                    50))
    assert summary['latency_max_us'] == pytest.approx(1500.0)
    # Ticks 5, 15, ... are 100 µs late: periods of 1.1 ms then 0.9 ms, |jitter| = 100 µs.
    assert summary['jitter_p99_us'] == pytest.approx(100.0, abs=1e-6)
    assert summary['overruns'] == 0


def test_unanswered_states_and_overruns():
    stats = RealtimeStats(0.001)
    stats.state_published(0, 0.0)
    stats.state_published(1, 0.001)
    assert stats.control_received(1, 0.0014) == pytest.approx(0.0004)
    assert stats.control_received(0, 0.0020) is None  # superseded: no latency sample
    stats.step_applied(0, None)
    stats.tick(0.0, 0)
    stats.tick(0.003, 2)
    summary = stats.summary()
    assert summary['overruns'] == 2 and summary['stale_steps'] == 1
    assert summary['latency_p99_us'] == pytest.approx(400.0)


def test_live_summary_covers_only_the_samples_since_the_last_one():
    stats = RealtimeStats(0.001)
    for k in range(10):  # latency 100 µs, on time
        stats.tick(k * 0.001)
        stats.state_published(k, k * 0.001)
        stats.control_received(k, k * 0.001 + 0.0001)
        stats.step_applied(k, k)
    first = stats.live_summary()
    for k in range(10, 20):  # latency 700 µs, every tick 200 µs late after the first
        tick = k * 0.001 + (0.0002 if k > 10 else 0.0)
        stats.tick(tick)
        stats.state_published(k, tick)
        stats.control_received(k, tick + 0.0007)
        stats.step_applied(k, k)
    second = stats.live_summary()
    assert first['latency_max_us'] == pytest.approx(100.0)
    assert second['latency_p50_us'] == pytest.approx(700.0)  # none of the first window's
    assert second['steps'] == 20 and second['fresh_control_ratio'] == 1.0  # counts: all
    assert first['jitter_p99_us'] == pytest.approx(0.0, abs=1e-6)
    # The window's periods start at the last tick of the previous one: 9 -> 10 is on time,
    # 10 -> 11 is 200 µs long, then on time again.
    assert second['jitter_p99_us'] == pytest.approx(np.percentile([0] + [200] + [0] * 8, 99))
    whole = stats.summary()
    assert whole['latency_p50_us'] == pytest.approx(400.0)  # the median of 100s and 700s


def realtime_run(out, delay, watchdog=0):
    """A 1 s real-time run of DSC-PE at 500 Hz whose controller busy-waits ``delay`` [s]
    before each /control; its summary (a failed run's too: it raises ExperimentError)."""
    params = out.parent / f'{out.name}.yaml'
    params.write_text(f'dsc_pe:\n  ros__parameters:\n    inject_delay_s: {delay}\n')
    return run_experiment(ExperimentSpec(example=1, controller='dsc_pe', duration=1.0,
                                         rate=500.0, mode='realtime', out=out,
                                         params=[params], control_timeout_steps=watchdog),
                          progress=open('/dev/null', 'w'))


STATISTICS = ('fresh_control_ratio', 'stale_steps', 'latency_p50_us', 'latency_p99_us',
              'latency_max_us', 'jitter_p99_us', 'overruns')


@pytest.mark.graph
def test_realtime_run_with_an_injected_delay_reports_its_statistics(tmp_path):
    # With the watchdog (5 periods at 500 Hz, docs/graph.md): without it a machine loaded
    # for tens of ms lets Example 1 (x1**3) diverge on held controls. A stop reports the
    # statistics so far (the watchdog watches from step 0: a divergence fails).
    out = tmp_path / 'delayed'
    try:
        summary = realtime_run(out, 0.0008, watchdog=5)
    except ExperimentError:
        summary = json.loads((out / 'summary.json').read_text())
        assert_ended_by_load(summary['fault'])
        assert 0 <= summary['fresh_control_ratio'] < 1
        completed = False
    else:
        completed = True
    assert summary['mode'] == 'realtime' and summary['steps'] == 500
    for key in STATISTICS:
        assert np.isfinite(summary[key]), key
    assert summary['latency_p50_us'] <= summary['latency_p99_us'] <= summary['latency_max_us']
    # Real-time defaults: /clock every 10 steps; SCHED_FIFO 80 where this user may use it.
    assert summary['clock_period_steps'] == 10
    refused = fifo_refused(REALTIME_PRIORITY)
    assert (summary['realtime_priority'], summary['realtime_priority_reason']) == (
        (0, f'SCHED_FIFO refused here ({refused}): normal scheduling') if refused
        else (REALTIME_PRIORITY, 'SCHED_FIFO permitted'))
    assert Path(summary['bag']).is_dir()
    if not completed:
        return
    # Each step's control is either fresh or stale.
    assert summary['fresh_control_ratio'] * summary['steps'] + summary['stale_steps'] \
        == pytest.approx(summary['steps'])
    for name in (t.name for t in topics.RECORDED_TOPICS):
        assert summary['topics'][name]['published'] == summary['topics'][name]['recorded']
    assert summary['topics']['/plant/state']['published'] + summary['overruns'] == 501
    # Every step the plant skipped is integrated by the controller with its sample held.
    assert summary['controller_held_steps'] >= summary['overruns']


@pytest.mark.graph
@pytest.mark.perf
def test_realtime_run_measures_an_injected_delay(tmp_path):
    plain = realtime_run(tmp_path / 'plain', 0.0)
    delayed = realtime_run(tmp_path / 'delayed', 0.0008)
    # The controller busy-waits 800 µs before each /control: no latency can be shorter, and
    # the median grows, by less than 800 µs where load already queues the plain run's
    # messages (the busy-wait overlaps that queueing), so only the direction is asserted.
    assert delayed['latency_p50_us'] >= 800.0
    assert delayed['latency_p50_us'] > plain['latency_p50_us']
    assert delayed['fresh_control_ratio'] <= plain['fresh_control_ratio'] + 0.2
