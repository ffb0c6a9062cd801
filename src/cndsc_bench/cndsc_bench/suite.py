"""The benchmarks of `make bench` (:func:`run_suite`): printed tables, nothing asserted.

1. Core: DSC step time for n = 3 with 217 RBF nodes (target <= 30 µs) and the in-process
   sampled loop rate (target >= 20 000 steps/s).
2. Graph: lockstep steps/s of the four nodes with recording, from the bag's receive times,
   against a raw rclpy ping-pong between two processes measured in the same run (target
   >= 80 % of the ping-pong round-trip rate).
3. Lockstep and real time: mode × rate (and the real-time choices, each taken back once)
   → steps/s, fresh control ratio, latency p50 / p99, jitter p99, overruns, RMS e1 and its
   ratio to lockstep (targets at 1 kHz: fresh >= 99.5 %, p99 < 1 ms, RMS within 10 %).
4. The composed graph (:mod:`cndsc_bench.composed`): lockstep steps/s and CPU per step against
   separate processes, alternating, and the in-process loop; real time at 1 kHz both ways.
5. Analysis of a 20 s, 1 kHz bag: reading (numpy fast path and rosbags decoding alone), metrics
   and all figures (target < 5 s).
"""

import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cndsc_analysis.bag import RunReader, read_run
from cndsc_analysis.figures import write_figures
from cndsc_analysis.metrics import compute_metrics
from cndsc_analysis.run_dir import analyze_run_dir
from cndsc_bench.composed import bag_steps_per_s, composed_section
from cndsc_bench.load_harness import LOADS, harness_rows, harness_table, wakeup_floor
from cndsc_bench.pingpong import run_pingpong
from cndsc_core.builders import build_controller, build_plant
from cndsc_core.reference import Sine
from cndsc_core.registry import resolve
from cndsc_core.simulate import simulate_sampled
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.inprocess import run_inprocess
from cndsc_tools.orchestration import run_experiment
from cndsc_tools.supervision import ExperimentError

__all__ = ['run_suite']


def machine():
    """One line naming the machine the numbers come from."""
    cpu = 'unknown CPU'
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return f'{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}'


def bench_controller_step(kind, steps=20000):
    """Mean and median µs of controller.step_values on a recorded example-3 trajectory."""
    plant = build_plant(3)
    trajectory = simulate_sampled(plant, build_controller(kind, plant), Sine(), steps / 1000,
                                  0.001)
    controller = build_controller(kind, plant)
    samples = np.empty(steps)
    clock = time.perf_counter
    for k in range(steps):
        x = trajectory.x[k]
        start = clock()
        controller.step_values(trajectory.t[k], x, trajectory.y_r[k], trajectory.dy_r[k],
                               0.001)
        samples[k] = clock() - start
    return 1e6 * samples.mean(), 1e6 * np.median(samples)


def bench_loop(kind, duration=20.0):
    """In-process sampled loop: steps per second."""
    plant = build_plant(1)
    controller = build_controller(kind, plant)
    start = time.perf_counter()
    simulate_sampled(plant, controller, Sine(), duration, 0.001)
    return (round(duration * 1000) + 1) / (time.perf_counter() - start)


def bench_analysis(run_dir, scratch):
    """Seconds to read a bag, compute the metrics, draw the figures, and all of analyze."""
    start = time.perf_counter()
    run = read_run(run_dir)
    read = time.perf_counter()
    compute_metrics(run)
    metrics = time.perf_counter()
    (scratch / 'figures').mkdir()
    write_figures(run, scratch / 'figures')
    figures = time.perf_counter()
    analyze_run_dir(run_dir, scratch / 'analysis')
    total = time.perf_counter() - figures
    with RunReader(run_dir) as reader:
        rosbags_start = time.perf_counter()
        reader.run(fast=False)
        rosbags_only = time.perf_counter() - rosbags_start
    return (f'read {read - start:.2f} s (rosbags decoding only: {rosbags_only:.2f} s), '
            f'metrics {metrics - read:.3f} s, figures {figures - metrics:.2f} s; '
            f'analyze_run_dir (all of it) {total:.2f} s (target < 5 s)')


def floor_row(priority):
    """The platform's own noise, a row of the table: how late a lone thread wakes for
    absolute 1 ms deadlines (SCHED_FIFO ``priority`` where permitted;
    :func:`cndsc_bench.load_harness.wakeup_floor`)."""
    floor = wakeup_floor(priority, 0.001, 5000)
    return (f'| {floor["scheduling"]} | p50 {floor["p50_us"]:.0f} µs, p99 '
            f'{floor["p99_us"]:.0f} µs, max {floor["max_us"]:.0f} µs | '
            f'{100 * floor["late_fraction"]:.2f} % |')


#: (mode, rate, /clock period P, SCHED_FIFO priority of plant and controller); None = the
#: run_experiment.py default (lockstep: P = 1, priority 0; real time: P = 10, priority 80
#: where permitted). The real-time rows after the default one take one choice back each.
REALTIME_VARIANTS = (
    ('lockstep', 1000.0, None, None),
    ('realtime', 1000.0, None, None),
    ('realtime', 1000.0, 1, None),
    ('realtime', 1000.0, None, 0),
    ('realtime', 1000.0, 1, 0),
    ('lockstep', 500.0, None, None),
    ('realtime', 500.0, None, None),
)


def realtime_table(scratch, duration, progress):
    """Markdown table mode × rate (× the real-time choices) → steps/s, fresh ratio, latency,
    jitter, overruns, RMS e1 and its ratio to the lockstep run at the same rate
    (the runs' progress goes to ``progress``)."""
    lines = ['| mode | rate | /clock every | priority | steps/s | fresh control | '
             'latency p50 / p99 | jitter p99 | overruns | RMS e1 | RMS e1 / lockstep |',
             '|---|---|---|---|---|---|---|---|---|---|---|']
    lockstep_rms = {}
    for index, (mode, rate, clock, priority) in enumerate(REALTIME_VARIANTS):
        out = scratch / f'{mode}_{rate:.0f}_{index}'
        try:
            s = run_experiment(ExperimentSpec(example=1, controller='dsc_pe',
                                              duration=duration, rate=rate, mode=mode,
                                              out=out, clock_period_steps=clock,
                                              realtime_priority=priority),
                               progress=progress)
        except ExperimentError as error:
            lines.append(f'| {mode} | {rate:.0f} Hz | {clock or "default"} | '
                         f'{"default" if priority is None else priority} | failed: '
                         f'{str(error).splitlines()[0]} | | | | | | |')
            continue
        if mode == 'lockstep':
            lockstep_rms[rate] = s['rms_e1']
            timing = '| (waits) | | | |'
        else:
            timing = (f'| {100 * s["fresh_control_ratio"]:.2f} % | '
                      f'{s["latency_p50_us"]:.0f} / {s["latency_p99_us"]:.0f} µs | '
                      f'{s["jitter_p99_us"]:.0f} µs | {s["overruns"]} |')
        ratio = s['rms_e1'] / lockstep_rms[rate] if rate in lockstep_rms else float('nan')
        lines.append(f'| {mode} | {rate:.0f} Hz | {s["clock_period_steps"]} steps | '
                     f'{s["realtime_priority"]} | {s["steps_per_s"]:,.0f} {timing} '
                     f'{s["rms_e1"]:.3e} | {ratio:.3f} |')
    return '\n'.join(lines)


def campaign_table(scratch, duration=20.0):
    """Campaigns: in-process points/s with 1 and 2 local Dask workers (goal >= 1.8x), and the
    campaign's overhead per point against the run itself (goal <= 5 %): the campaign's wall
    time with 1 worker against the points' own times on the worker (rows' wall_time_s), and
    against the same points run alone in this process."""
    import csv

    import yaml

    from cndsc_tools.campaigns.campaign import run_campaign
    from cndsc_tools.campaigns.spec import load_campaign
    from cndsc_tools.inprocess import run_inprocess
    spec = Path(scratch) / 'campaign_bench.yaml'
    spec.write_text(yaml.safe_dump({'base': {'example': 1, 'duration': duration}, 'grid': {
        'controller': ['dsc_pe', 'dsc_classic'], 'controller.sigma_scale': [0.5, 1.0, 2.0, 4.0]}}))
    points = load_campaign(spec).points()
    load = os.getloadavg()[0]
    start = time.perf_counter()
    for point in points:
        run_inprocess(point.experiment(Path(scratch) / 'alone', Path(scratch) / 'alone.yaml'))
    alone = (time.perf_counter() - start) / len(points)
    walls, own = {}, {}
    for workers in (1, 2):
        out = Path(scratch) / f'campaign_{workers}'
        start = time.perf_counter()
        summary = run_campaign(spec, out, workers=workers, progress=False)
        walls[workers] = (summary['wall_s'], time.perf_counter() - start)
        with open(out / 'results.csv', newline='') as handle:
            own[workers] = sum(float(row['wall_time_s']) for row in csv.DictReader(handle))
    per_point = walls[1][0] / len(points)
    lines = [f'{len(points)} in-process points of {duration:g} s at 1 kHz (example 1, DSC-PE and '
             'DSC-CLASSIC × 4 sigma_scale); points/s from the first submission to the last '
             f'row, and with the local cluster\'s start-up; load average before: '
             f'{load:.2f} on {os.cpu_count()} CPUs\n',
             '| what | result | goal |', '|---|---|---|']
    for workers, (wall, total) in walls.items():
        lines.append(f'| {workers} worker{"s" * (workers > 1)} | {len(points) / wall:.2f} '
                     f'points/s ({len(points) / total:.2f} with start-up {total - wall:.1f} s) '
                     '| |')
    lines.append(f'| 2 workers / 1 worker | {walls[1][0] / walls[2][0]:.2f}× | >= 1.8× |')
    lines.append(f'| overhead per point, 1 worker, against the point\'s own time on the worker | '
                 f'{100 * (walls[1][0] / own[1] - 1):+.1f} % '
                 f'({per_point - own[1] / len(points):+.3f} s) | <= 5 % |')
    lines.append(f'| overhead per point, 1 worker, against the run alone in this process '
                 f'({alone:.3f} s, timed before: a changing load skews it) | '
                 f'{100 * (per_point / alone - 1):+.1f} % | <= 5 % |')
    return '\n'.join(lines)

def run_suite(duration, round_trips, load_runs, examples_dir):
    """Print every table of ``make bench``.

    Parameters
    ----------
    duration : float
        Sim time of the graph runs [s].
    round_trips : int
        Ping-pong count.
    load_runs : int
        Real-time runs per (load, layout, rate) of the load harness.
    examples_dir : Path
        The repository's examples/ (the plugin and the external node measured).
    """
    plugin = f'{Path(examples_dir) / "surface_law.py"}:SurfaceLaw'
    external_node = Path(examples_dir) / 'surface_law_node.py'
    print(f'Machine: {machine()}\n')

    print('## Core (in-process, no ROS)\n')
    print('| what | result | target |\n|---|---|---|')
    for kind in ('dsc_pe', 'dsc_classic'):
        mean, median = bench_controller_step(kind)
        print(f'| {kind} step, n = 3, 217 nodes | mean {mean:.1f} µs, median {median:.1f} µs '
              f'| <= 30 µs |')
    for kind in ('dsc_pe', 'dsc_classic'):
        print(f'| in-process loop, {kind} (RK4 plant + controller) | '
              f'{bench_loop(kind):,.0f} steps/s | >= 20 000 steps/s |')

    print('\n## Graph, lockstep with recording vs raw rclpy ping-pong (same run)\n')
    with tempfile.TemporaryDirectory() as scratch, open(os.devnull, 'w') as quiet:
        rows = []
        for variant in ('single', 'events'):
            result = run_pingpong(variant, round_trips)
            rows.append((f'ping-pong, {variant} executor', result))
        graph = {}
        #: (label, executor, /clock period, SCHED_FIFO priority of plant and controller,
        #: controller spec, controller command)
        variants = (('events', 'events', None, None, 'dsc_pe', None),
                    ('single', 'single', None, None, 'dsc_pe', None),
                    ('events, /clock every 10', 'events', 10, None, 'dsc_pe', None),
                    ('events, /clock every 10, SCHED_FIFO 80', 'events', 10, 80, 'dsc_pe',
                     None),
                    ('events, plugin surface_law', 'events', None, None, plugin, None),
                    ('events, external rclpy node surface_law_node (single executor)',
                     'events', None, None, None, f'{sys.executable} {external_node}'))
        for index, (label, executor, clock, priority, spec, command) in enumerate(variants):
            params = Path(scratch) / f'{executor}_{index}.yaml'
            controller = [] if command else [resolve(spec).name]  # a command takes no params
            params.write_text(''.join(
                f'{node}:\n  ros__parameters:\n    executor: {executor}\n'
                for node in ('plant', 'reference', *controller, 'recorder')))
            out = Path(scratch) / f'graph_{index}'
            try:
                summary = run_experiment(ExperimentSpec(
                    example=1, controller=spec, duration=duration, out=out,
                    params=[params], clock_period_steps=clock, realtime_priority=priority,
                    controller_command=command), progress=quiet)
            except ExperimentError as error:
                print(f'lockstep graph, {label}: failed: {str(error).splitlines()[0]}')
                continue
            graph[label] = (executor, bag_steps_per_s(out / 'bag'), summary['steps_per_s'])
        print('| what | steps or round trips /s | p50 round trip |\n|---|---|---|')
        pingpong = {}
        for label, result in rows:
            rate = result.get('round_trips_per_s', float('nan'))
            pingpong[label.rsplit(', ', 1)[1].split()[0]] = rate
            print(f'| {label} | {rate:,.0f} ({result["status"]}) | '
                  f'{result.get("p50_us", float("nan")):.0f} µs |')
        for label, (_, bag_rate, plant_rate) in graph.items():
            print(f'| lockstep graph, 4 nodes + recording, {label} | '
                  f'{bag_rate:,.0f} (bag receive times; plant clock {plant_rate:,.0f}) | |')
        print()
        for label, (executor, bag_rate, _) in graph.items():
            print(f'Lockstep / ping-pong, {label}: {100 * bag_rate / pingpong[executor]:.0f} % '
                  '(target >= 80 %)')

        print('\n## Lockstep and real time, 4 nodes + recording (example 1, DSC-PE)\n')
        print(realtime_table(Path(scratch), duration, quiet))
        print('\nThe platform\'s floor: lateness of a lone thread waking for 1 ms deadlines '
              '(5 000 wake-ups, no graph running)\n')
        print('| scheduling | lateness | late by > half a period (500 µs) |\n|---|---|---|')
        for priority in (0, 80):
            print(floor_row(priority))

        print()
        print(composed_section(Path(scratch), duration, 2, quiet))

        print('\n## Real time under load (cndsc_bench.load_harness; example 1, DSC-PE)\n')
        rates = (1000.0, 500.0)
        lockstep_rms = {rate: run_inprocess(ExperimentSpec(
            example=1, controller='dsc_pe', duration=duration, rate=rate,
            out=Path(scratch) / 'unused')).metrics['rms_e1'] for rate in rates}
        rows = harness_rows(LOADS, ('separate', 'composed'), rates, load_runs,
                            duration, Path(scratch) / 'load')
        print(harness_table(rows, lockstep_rms))

        print('\n## Analysis of a 20 s, 1 kHz bag\n')
        out = Path(scratch) / 'analysis_run'
        run_experiment(ExperimentSpec(example=1, controller='dsc_pe', duration=20.0, out=out),
                       progress=quiet)
        print(bench_analysis(out, Path(scratch)))

        print('\n## Campaigns (in-process points on a local Dask cluster)\n')
        print(campaign_table(Path(scratch)))
