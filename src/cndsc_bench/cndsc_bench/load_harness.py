"""Real time beside a chosen load: the load, the platform's wake-up floor measured beside it,
and the runs' outcomes and timing in one table (``scripts/load_harness.py``, ``make bench``).

Loads (:class:`Load`): ``none``; ``busyN``, N normal-priority processes each spinning a
Python busy loop; ``lockstep``, a second graph running in lockstep (its own domain) for as
long as the runs last. The floor (:func:`wakeup_floor`) is a lone thread, at the runs'
SCHED_FIFO priority where permitted, sleeping to absolute deadlines one period apart: the
fraction of its wake-ups more than half a period late is what the machine itself costs a
step, and the runs' stale fraction is read beside it.

Nothing here asserts a speed: the rows are measurements of one machine at one hour.
"""

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from cndsc_tools.experiment import REALTIME_PRIORITY, ExperimentSpec, fifo_refused
from cndsc_tools.orchestration import run_experiment
from cndsc_tools.supervision import ExperimentError

__all__ = ['Load', 'wakeup_floor', 'harness_run', 'harness_rows', 'harness_table', 'LOADS']

#: The loads a harness run can stand beside (busyN takes any N >= 1).
LOADS = ('none', 'busy2', 'lockstep')
#: A busy loop of normal priority.
BUSY_LOOP = 'while True: pass'
#: A second graph in lockstep (its own process and domain) until SIGINT; argv[1]: its --out.
LOCKSTEP_LOAD = '''
import sys
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.orchestration import run_experiment
from cndsc_tools.supervision import ExperimentError
try:
    run_experiment(ExperimentSpec(example=1, controller='dsc_pe', duration=100000.0,
                                  out=sys.argv[1]))
except ExperimentError as error:
    sys.exit(error.exit_code)
'''


def _busy_count(load):
    if load.startswith('busy'):
        count = load[4:]
        if count.isdigit() and int(count) >= 1:
            return int(count)
    raise ValueError(f'load: {load!r} is not none, busyN (N >= 1) or lockstep')


class Load:
    """A load beside the runs, started on entry and ended (by PID) on exit.

    Parameters
    ----------
    kind : str
        ``none``, ``busyN`` or ``lockstep``.
    scratch : Path
        Where the lockstep graph writes its run (``lockstep`` only).
    """

    def __init__(self, kind: str, scratch: Path | None = None):
        if kind not in ('none', 'lockstep'):
            _busy_count(kind)
        self.kind = kind
        self.scratch = Path(scratch or tempfile.gettempdir())
        self.processes = []

    def __enter__(self):
        if self.kind.startswith('busy'):
            self.processes = [subprocess.Popen([sys.executable, '-c', BUSY_LOOP])
                              for _ in range(_busy_count(self.kind))]
        elif self.kind == 'lockstep':
            self._start_lockstep()
        return self

    def _start_lockstep(self):
        out = self.scratch / f'load_lockstep_{os.getpid()}_{time.monotonic_ns()}'
        process = subprocess.Popen([sys.executable, '-c', LOCKSTEP_LOAD, str(out)],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.processes = [process]
        # The load is on once the graph steps: its first progress line.
        said = ''
        for line in process.stderr:
            if line.startswith('step '):
                break
            said = line.strip() or said
        else:
            raise RuntimeError(f'load lockstep: the second graph ended (exit '
                               f'{process.wait()}) before it stepped: {said}')
        threading.Thread(target=process.stderr.read, daemon=True).start()  # keep it drained

    def __exit__(self, *_exc):
        for process in self.processes:
            if process.poll() is None:
                process.send_signal(signal.SIGINT if self.kind == 'lockstep'
                                    else signal.SIGKILL)
        for process in self.processes:
            try:
                process.wait(30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        self.processes = []
        return False


def wakeup_floor(priority: int, period_s: float = 0.001, wakeups: int = 3000) -> dict:
    """How late a lone thread wakes for absolute deadlines ``period_s`` apart.

    Parameters
    ----------
    priority : int
        SCHED_FIFO priority of the thread (0: normal scheduling; refused: normal, said so).
    period_s : float
        Deadline spacing [s].
    wakeups : int
        Deadlines to wait for.

    Returns
    -------
    dict
        ``late_fraction`` (wake-ups more than half a period late: the floor's one
        definition), ``p50_us``, ``p99_us``, ``max_us`` of the lateness, ``scheduling``.
    """
    result = {}

    def measure():
        scheduling = 'normal scheduling'
        if priority:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
                scheduling = f'SCHED_FIFO {priority}'
            except OSError as error:
                scheduling = f'normal scheduling (SCHED_FIFO refused: {error.strerror})'
        late = np.empty(wakeups)
        start = time.monotonic()
        for k in range(wakeups):
            deadline = start + (k + 1) * period_s
            remaining = deadline - time.monotonic()
            if remaining > 0:
                time.sleep(remaining)
            late[k] = time.monotonic() - deadline
        result.update(scheduling=scheduling, late=late)

    thread = threading.Thread(target=measure)  # its own policy, not the caller's
    thread.start()
    thread.join()
    late = result['late']
    return {'scheduling': result['scheduling'],
            'late_fraction': float(np.mean(late > period_s / 2)),
            'p50_us': float(np.percentile(late, 50) * 1e6),
            'p99_us': float(np.percentile(late, 99) * 1e6),
            'max_us': float(late.max() * 1e6)}


def harness_run(out: Path, layout: str, rate: float, duration: float, example: int = 1,
                controller: str = 'dsc_pe', **options) -> dict:
    """One real-time run; its row.

    Returns
    -------
    dict
        ``status`` ('completed', or the fault's kind from summary.json: 'stale_control' for
        the watchdog, 'divergence', ...), ``fault`` (the line), and from the plant's
        statistics (a failed run's: so far) ``fresh_control_ratio``, ``latency_p50_us`` /
        ``p99`` / ``max``, ``stale_steps``, ``steps``, the controller's ``skipped`` (held)
        steps and ``answered`` steps, and ``rms_e1`` (None where the bag had too little).
    """
    spec = ExperimentSpec(example=example, controller=controller, duration=duration,
                          rate=rate, mode='realtime', out=out,
                          composed=layout == 'composed', **options)
    with open(os.devnull, 'w') as quiet, contextlib.redirect_stdout(quiet):
        try:
            summary = run_experiment(spec, progress=quiet)
        except ExperimentError as error:
            if error.exit_code in (130, 143):  # SIGINT / SIGTERM: the harness stops
                raise
            summary = json.loads((Path(out) / 'summary.json').read_text())
    fault = summary.get('fault') or {}
    return {'status': summary.get('status') if not fault else fault['kind'],
            'fault': fault.get('message', ''),
            **{name: summary.get(name) for name in (
                'fresh_control_ratio', 'latency_p50_us', 'latency_p99_us', 'latency_max_us',
                'stale_steps', 'steps', 'rms_e1')},
            'skipped': summary.get('controller_held_steps'),
            'answered': summary.get('controller_answered_steps')}


def harness_rows(loads, layouts, rates, runs, duration, scratch, progress=None):
    """Every (load, layout, rate) × ``runs`` real-time runs beside its load, with the floor
    measured beside the same load first; the rows (dicts), in order."""
    priority = 0 if fifo_refused(REALTIME_PRIORITY) else REALTIME_PRIORITY
    rows = []
    for load in loads:
        beside = Load(load, scratch)
        try:
            beside.__enter__()
        except RuntimeError as error:  # the load itself did not come up: said in its rows
            beside.__exit__(None, None, None)
            rows += [{'load': load, 'layout': layout, 'rate': rate, 'run': 0,
                      'status': 'load failed', 'fault': str(error), 'floor': float('nan'),
                      'floor_p99_us': float('nan')} for rate in rates for layout in layouts]
            continue
        try:
            for rate in rates:
                floor = wakeup_floor(priority, 1.0 / rate)
                for layout in layouts:
                    for index in range(runs):
                        out = Path(scratch) / f'{load}_{layout}_{rate:.0f}_{index}'
                        row = harness_run(out, layout, rate, duration)
                        row.update(load=load, layout=layout, rate=rate, run=index,
                                   floor=floor['late_fraction'], floor_p99_us=floor['p99_us'])
                        rows.append(row)
                        if progress:
                            print(json.dumps(row), file=progress, flush=True)
        finally:
            beside.__exit__(None, None, None)
    return rows


def _span(values, fmt):
    values = [v for v in values if v is not None and v == v]
    if not values:
        return '-'
    low, high = min(values), max(values)
    return fmt.format(low) if low == high else f'{fmt.format(low)}-{fmt.format(high)}'


def harness_table(rows, lockstep_rms: dict | None = None) -> str:
    """Markdown: one line per (load, layout, rate): runs, completed, stopped by the watchdog,
    diverged, the floor, stale fraction, latency p50 / p99 / max, skipped steps and RMS e1
    against lockstep (``lockstep_rms``: rate -> RMS e1 of the lockstep run)."""
    lines = ['| load | layout | rate | runs | completed | watchdog | diverged | floor (late '
             '> P/2) | stale | latency p50 | p99 | max | skipped | RMS e1 / lockstep |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    groups = {}
    for row in rows:
        groups.setdefault((row['load'], row['layout'], row['rate']), []).append(row)
    for (load, layout, rate), group in groups.items():
        count = {status: sum(r['status'] == status for r in group)
                 for status in ('completed', 'stale_control', 'divergence')}
        stale = [1 - r['fresh_control_ratio'] for r in group
                 if r.get('fresh_control_ratio') is not None]
        ratio = [r['rms_e1'] / lockstep_rms[rate] for r in group
                 if r.get('rms_e1') is not None and lockstep_rms and rate in lockstep_rms]
        lines.append(
            f'| {load} | {layout} | {rate:.0f} Hz | {len(group)} | {count["completed"]} | '
            f'{count["stale_control"]} | {count["divergence"]} | '
            f'{_span([100 * r["floor"] for r in group], "{:.2f}")} % | '
            f'{_span([100 * s for s in stale], "{:.2f}")} % | '
            f'{_span([r.get("latency_p50_us") for r in group], "{:.0f}")} µs | '
            f'{_span([r.get("latency_p99_us") for r in group], "{:.0f}")} µs | '
            f'{_span([r.get("latency_max_us") for r in group], "{:.0f}")} µs | '
            f'{_span([r.get("skipped") for r in group], "{:.0f}")} | '
            f'{_span(ratio, "{:.3f}")} |')
    return '\n'.join(lines)
