"""The skeleton graph's driver (:mod:`cndsc_bench.skeleton_node`): its four nodes composed in one
container or one process each, on a leased ROS domain; the steps/s its plant reports. No
rclpy here.
"""

import queue
import sys
import time

from cndsc_core import protocol
from cndsc_tools.supervision import Child, DomainLease, ros_environment, stop_together

__all__ = ['LAYOUTS', 'SkeletonError', 'run_skeleton']

LAYOUTS = ('separate', 'composed')
#: The nodes, plant first (named, not imported: that module needs rclpy).
NODES = [f'cndsc_bench.skeleton_node:Skeleton{name}'
         for name in ('Plant', 'Reference', 'Controller', 'Recorder')]
#: Wall time [s] a skeleton run may take, start-up included.
TIMEOUT_S = 120.0


class SkeletonError(RuntimeError):
    """A skeleton run that gave no rate (a node exited, or the time ran out)."""


def run_skeleton(layout, steps, log_dir):
    """Run ``steps`` lockstep steps of the skeleton graph; returns its steps/s.

    Parameters
    ----------
    layout : str
        'composed' (one container) or 'separate' (a process per node), as in LAYOUTS.
    steps : int
        Steps the plant drives.
    log_dir : pathlib.Path
        Created; each process's output goes into it.
    """
    if layout not in LAYOUTS:
        raise ValueError(f'layout must be one of {LAYOUTS} (got {layout!r})')
    plant = ['--node', NODES[0], '--ros-args', '-p', f'steps:={steps}']
    others = [['--node', spec] for spec in NODES[1:]]
    # The plant, which drives, starts last.
    groups = [sum(others, []) + plant] if layout == 'composed' else [*others, plant]
    events = queue.Queue()
    log_dir.mkdir(parents=True)
    with DomainLease() as lease:
        env = ros_environment(lease.domain_id)
        children = []
        try:
            for index, args in enumerate(groups):
                children.append(Child(f'skeleton{index}', 'skeleton',
                                      [sys.executable, '-m', 'cndsc_runtime.container', *args],
                                      env, events, log_dir))
            return _await_rate(children, events, steps)
        finally:
            stop_together(children, grace=2.0)


def _await_rate(children, events, steps):
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        try:
            _child, event = events.get(timeout=0.5)
        except queue.Empty:
            gone = [child for child in children if child.process.poll() is not None]
            if gone:
                raise SkeletonError(f'{gone[0].name} exited with code '
                                    f'{gone[0].process.returncode}: {gone[0].last_words()}'
                                    ) from None
            continue
        if isinstance(event, protocol.Skeleton) and event.steps == steps:
            return event.steps_per_s
    raise SkeletonError(f'no result within {TIMEOUT_S:.0f} s')
