"""The scheduling of a node process's threads: SCHED_FIFO for the critical path, what each
thread got, read back from the kernel (no rclpy).

A thread inherits its policy when it is created, so the policy is set on every thread that
exists (Fast DDS's receive, event and shared-memory threads included, made with the
participant at ``rclpy.init``) and every later thread inherits it. :func:`thread_report`
reads each task's policy back.
"""

import os
from pathlib import Path

from cndsc_core.checks import ParameterError

__all__ = ['use_realtime_priority', 'thread_report', 'POLICY_NAMES']

#: Names of the kernel's scheduling policies (sched(7)).
POLICY_NAMES = {os.SCHED_OTHER: 'SCHED_OTHER', os.SCHED_FIFO: 'SCHED_FIFO',
                os.SCHED_RR: 'SCHED_RR', os.SCHED_BATCH: 'SCHED_BATCH',
                os.SCHED_IDLE: 'SCHED_IDLE'}

TASKS = Path('/proc/self/task')


def use_realtime_priority(priority: int) -> None:
    """Put every thread of this process on SCHED_FIFO at ``priority`` (threads made later
    inherit it); 0 leaves the normal scheduler. Raises ParameterError when the OS refuses (no
    root, CAP_SYS_NICE or ``ulimit -r``)."""
    if not priority:
        return
    try:
        for thread_id in os.listdir(TASKS):
            os.sched_setscheduler(int(thread_id), os.SCHED_FIFO, os.sched_param(priority))
    except OSError as error:
        raise ParameterError(
            f'realtime_priority: {priority} needs SCHED_FIFO, which this process may not use '
            f'({error.strerror}); run as root or with CAP_SYS_NICE or an rtprio limit '
            f'(ulimit -r), or set 0') from None


def thread_report() -> list:
    """Every thread of this process as the kernel schedules it now.

    Returns
    -------
    list of dict
        ``tid``, ``comm`` (the thread's name), ``policy`` (e.g. 'SCHED_FIFO') and
        ``priority``; threads that ended while being read are left out.
    """
    threads = []
    for entry in sorted(os.listdir(TASKS), key=int):
        tid = int(entry)
        try:
            comm = (TASKS / entry / 'comm').read_text().strip()
            policy = os.sched_getscheduler(tid)
            priority = os.sched_getparam(tid).sched_priority
        except OSError:  # the thread has ended
            continue
        threads.append({'tid': tid, 'comm': comm,
                        'policy': POLICY_NAMES.get(policy, str(policy)), 'priority': priority})
    return threads
