"""The composed graph against separate processes and the in-process loop: a section of
``make bench``.

Example 1, DSC-PE, with recording. Separate and composed runs alternate, N pairs of each, so
that both meet the same load. Lockstep: steps/s from the bag's receive times, and CPU per step
of all node processes (their rusage), against the in-process loop (the compute floor: the same
plant and law, no ROS). Real time at 1 kHz with the mode's defaults: fresh ratio, latency,
jitter, overruns.
"""

import resource
import time

from cndsc_analysis.bag import read_run
from cndsc_bench.skeleton import SkeletonError, run_skeleton
from cndsc_core.builders import build_controller, build_plant
from cndsc_core.reference import Sine
from cndsc_core.simulate import simulate_sampled
from cndsc_core.timebase import seconds
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.orchestration import run_experiment
from cndsc_tools.supervision import ExperimentError

__all__ = ['composed_section', 'bag_steps_per_s']

LAYOUTS = ('separate', 'composed')


def bag_steps_per_s(bag_dir):
    """Lockstep rate seen by the recorder: steps / (last /control − first state) receive."""
    run = read_run(bag_dir)
    span_ns = run.control.recv_ns[-1] - run.state.recv_ns[0]
    return (len(run.control) - 1) / seconds(span_ns)


def children_cpu_s():
    """CPU seconds (user + system) of every child process waited for so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_measured(out, duration, progress, **options):
    """One run: (summary, CPU seconds of its node processes), or (error line, None)."""
    cpu = children_cpu_s()
    try:
        summary = run_experiment(ExperimentSpec(example=1, controller='dsc_pe',
                                                duration=duration, out=out, **options),
                                 progress=progress)
    except ExperimentError as error:
        return str(error).splitlines()[0], None
    return summary, children_cpu_s() - cpu


def in_process_floor(duration):
    """The in-process loop (RK4 plant + DSC-PE, no ROS): steps/s and CPU µs per step."""
    plant = build_plant(1)
    controller = build_controller('dsc_pe', plant)
    wall, cpu = time.perf_counter(), time.process_time()
    simulate_sampled(plant, controller, Sine(), duration, 0.001)
    steps = round(duration * 1000) + 1
    return steps / (time.perf_counter() - wall), 1e6 * (time.process_time() - cpu) / steps


def skeleton_table(scratch, steps, pairs):
    """Markdown: the skeleton's steps/s in both layouts (alternating) and their ratio."""
    lines = ['| layout | skeleton steps/s (no model, no law, no bag) |', '|---|---|']
    rates = {layout: [] for layout in LAYOUTS}
    for index in range(pairs):
        for layout in LAYOUTS:
            try:
                rate = run_skeleton(layout, steps, scratch / f'skeleton_{layout}{index}')
            except SkeletonError as error:
                lines.append(f'| {layout} | failed: {error} |')
                continue
            rates[layout].append(rate)
            lines.append(f'| {layout} | {rate:,.0f} |')
    if all(rates.values()):
        separate, composed = (sum(rates[k]) / len(rates[k]) for k in LAYOUTS)
        lines.append(f'\nSkeleton composed / separate: {composed / separate:.2f}× steps/s.')
    return '\n'.join(lines)


def lockstep_table(scratch, duration, pairs, progress):
    """Markdown: each lockstep run's steps/s and CPU per step (all node processes, start-up
    and stop left out: the CPU of a 1 s run of the same layout is subtracted), the in-process
    loop's, then the ratios."""
    lines = ['| layout | /clock every | steps/s (bag receive times) | CPU per step, all nodes |',
             '|---|---|---|---|']
    fixed = {}  # layout -> (CPU s, steps) of a 1 s run: start-up, stop, 1001 steps
    for layout in LAYOUTS:
        summary, cpu = run_measured(scratch / f'short_{layout}', 1.0, progress,
                                    composed=layout == 'composed')
        fixed[layout] = (cpu or 0.0, summary['steps'] if cpu is not None else 0)
    rates = {layout: [] for layout in LAYOUTS}
    cases = [(layout, None) for _ in range(pairs) for layout in LAYOUTS]
    cases.append(('composed', 10))
    for index, (layout, clock) in enumerate(cases):
        out = scratch / f'lockstep_{index}_{layout}'
        summary, cpu = run_measured(out, duration, progress, clock_period_steps=clock,
                                    composed=layout == 'composed')
        if cpu is None:
            lines.append(f'| {layout} | {clock or 1} | failed: {summary} | |')
            continue
        rate = bag_steps_per_s(out / 'bag')
        if clock is None:
            rates[layout].append(rate)
        base_cpu, base_steps = fixed[layout]
        per_step = (cpu - base_cpu) / (summary['steps'] - base_steps)
        lines.append(f'| {layout} | {clock or 1} | {rate:,.0f} | {1e6 * per_step:.0f} µs |')
    floor_rate, floor_cpu = in_process_floor(duration)
    lines.append(f'| in-process loop (no ROS) | | {floor_rate:,.0f} | {floor_cpu:.0f} µs |')
    lines.append('\nCPU of all node processes in a whole 1 s run (start-up, 1 001 steps, '
                 'stop): ' + ', '.join(f'{layout} {fixed[layout][0]:.2f} s'
                                       for layout in LAYOUTS) + '.')
    if all(rates.values()):
        separate, composed = (sum(rates[k]) / len(rates[k]) for k in LAYOUTS)
        lines.append(f'Composed / separate: {composed / separate:.2f}× steps/s (mean of '
                     f'{pairs} alternating pairs; goal >= 3×). Composed / in-process loop: '
                     f'{100 * composed / floor_rate:.0f} %.')
    return '\n'.join(lines)


def realtime_table(scratch, duration, pairs, progress):
    """Markdown: real time at 1 kHz with the defaults, separate and composed alternating."""
    lines = ['| layout | priority | fresh control | latency p50 / p99 | jitter p99 | overruns '
             '| RMS e1 | CPU per step, all nodes |', '|---|---|---|---|---|---|---|---|']
    for index in range(pairs):
        for layout in LAYOUTS:
            out = scratch / f'realtime_{index}_{layout}'
            s, cpu = run_measured(out, duration, progress, mode='realtime',
                                  composed=layout == 'composed')
            if cpu is None:
                lines.append(f'| {layout} | | failed: {s} | | | | | |')
                continue
            lines.append(f'| {layout} | {s["realtime_priority"]} | '
                         f'{100 * s["fresh_control_ratio"]:.2f} % | '
                         f'{s["latency_p50_us"]:.0f} / {s["latency_p99_us"]:.0f} µs | '
                         f'{s["jitter_p99_us"]:.0f} µs | {s["overruns"]} | '
                         f'{s["rms_e1"]:.3e} | {1e6 * cpu / s["steps"]:.0f} µs |')
    return '\n'.join(lines)


def composed_section(scratch, duration, pairs, progress):
    """The section `make bench` prints."""
    return (f'## Composed graph against separate processes (example 1, DSC-PE, {duration:g} s, '
            f'recording)\n\nLockstep:\n\n'
            + lockstep_table(scratch, duration, pairs, progress)
            + '\n\nThe same per step without the nodes\' work (cndsc_bench.skeleton_node: the '
            'graph\'s topics, QoS, handshake and callbacks, which compute nothing), '
            f'{round(duration * 1000):,} steps:\n\n'
            + skeleton_table(scratch, round(duration * 1000), pairs)
            + '\n\nReal time at 1 kHz (defaults: /clock every 10, SCHED_FIFO 80 where '
            'allowed; composed: the whole container at that priority):\n\n'
            + realtime_table(scratch, duration, pairs, progress))
