"""The ping-pong benchmark's driver: both sides as child processes on a leased ROS domain.

:func:`run_pingpong` starts ``python -m cndsc_bench.pingpong_node echo`` and then ``... ping``
through :mod:`cndsc_tools.supervision`, waits for the ping side's result, and stops both.
A side that never delivers (or ignores SIGTERM) is reported as ``hangs`` instead of
stalling the caller. No rclpy here.
"""

import queue
import sys
import tempfile
import time
from pathlib import Path

from cndsc_core import protocol
from cndsc_tools.supervision import Child, DomainLease, ros_environment, stop_together

__all__ = ['VARIANTS', 'DEFAULT_VARIANTS', 'QOS_CHOICES', 'run_pingpong', 'format_table']

#: Mirrors cndsc_bench.pingpong_node (not imported: that module needs rclpy).
VARIANTS = ('single', 'events', 'multi', 'events_spin')
DEFAULT_VARIANTS = ('single', 'events', 'multi')
QOS_CHOICES = ('reliable:10', 'reliable:1', 'best_effort:10')
RESEND_AFTER_S = 0.25
MATCH_TIMEOUT_S = 15.0


def _side(side, variant, qos, count, warmup, timeout_s, echo_variant):
    return [sys.executable, '-m', 'cndsc_bench.pingpong_node', side, '--variant', variant,
            '--qos', qos, '--count', str(count), '--warmup', str(warmup),
            '--timeout', str(timeout_s), '--echo-variant', echo_variant]


def run_pingpong(variant, count=5000, domain_id=None, *, reliability='reliable', depth=10,
                 warmup=500, timeout_s=None, echo_variant=None):
    """Measure ``count`` round trips for one executor variant; return a result dict.

    Parameters
    ----------
    variant, echo_variant : str
        Executor of the ping and the echo side (one of :data:`VARIANTS`).
    count, warmup : int
        Round trips measured, after ``warmup`` unmeasured ones.
    domain_id : int, optional
        ROS_DOMAIN_ID; default a leased free one.
    reliability, depth
        QoS of both topics.
    timeout_s : float, optional
        Time for the round trips (default 20 s + 2 ms per round trip).

    Returns
    -------
    dict
        ``status`` 'ok' with ``round_trips_per_s``, ``p50_us``, ``p99_us``, ``max_us``,
        ``ping_cpu_us_per_rt`` and ``lost``; or 'hangs' (no pong at all), 'slow' (some, with
        ``partial_*`` figures), 'no match' or 'error', with a ``detail``.
    """
    echo_variant = echo_variant or variant
    if variant not in VARIANTS or echo_variant not in VARIANTS:
        raise ValueError(f'variant must be one of {VARIANTS}')
    if timeout_s is None:
        timeout_s = 20.0 + (count + warmup) * 0.002
    qos = f'{reliability}:{depth}'
    base = {'variant': variant, 'echo_variant': echo_variant, 'reliability': reliability,
            'depth': depth, 'count': count, 'warmup': warmup}
    hard_limit = timeout_s + MATCH_TIMEOUT_S + 5.0
    events = queue.Queue()
    with DomainLease(domain_id) as lease, tempfile.TemporaryDirectory() as logs:
        env = ros_environment(lease.domain_id)
        base['domain_id'] = lease.domain_id
        children = [Child('echo', 'echo', _side('echo', echo_variant, qos, count, warmup,
                                                timeout_s, echo_variant), env, events,
                          Path(logs))]
        try:
            children.append(Child('ping', 'ping', _side('ping', variant, qos, count, warmup,
                                                        timeout_s, echo_variant), env, events,
                                  Path(logs)))
            result = _await_result(children, events, time.monotonic() + hard_limit)
        finally:
            stop_together(children, grace=2.0)
    if result is None:
        return {**base, 'status': 'hangs', 'detail': f'no exit after {hard_limit:.0f} s'}
    if result.get('status') == 'timeout':
        got = result.get('received', 0)
        result['status'] = 'slow' if got > 0 else 'hangs'
        result['detail'] = (f'{got} of {count + warmup} pongs in {timeout_s:.0f} s '
                            f'({result.get("resent", 0)} pings re-sent after '
                            f'{RESEND_AFTER_S * 1000:.0f} ms silence)')
        if 'partial_round_trips_per_s' in result:
            result['detail'] += (f'; so far {result["partial_round_trips_per_s"]:.0f} rt/s, '
                                 f'p50 {result["partial_p50_us"]:.0f} us, '
                                 f'p99 {result["partial_p99_us"]:.0f} us')
    return {**base, **result}


def _await_result(children, events, deadline):
    """The ping side's result event; None at the deadline; an error dict if a side exits."""
    while time.monotonic() < deadline:
        try:
            _child, event = events.get(timeout=0.1)
        except queue.Empty:
            for child in children:
                if child.process.poll() is not None:
                    return {'status': 'error', 'detail': f'{child.name} exited with code '
                            f'{child.process.returncode}: {child.last_words()}'}
            continue
        if isinstance(event, protocol.Pingpong):
            return dict(event.result)
    return None


def format_table(results):
    """The results as a fixed-width text table."""
    header = (f"{'ping/echo':<13} {'qos':<15} {'status':<7} {'rt/s':>8} {'p50 us':>8} "
              f"{'p99 us':>8} {'max us':>9} {'cpu us/rt':>9} {'lost':>5}")
    lines = [header, '-' * len(header)]
    for r in results:
        qos = f"{r['reliability']}:{r['depth']}"
        name = r['variant']
        if r.get('echo_variant', name) != name:
            name = f"{name}/{r['echo_variant']}"
        if r.get('status') == 'ok':
            lines.append(f"{name:<13} {qos:<15} {'ok':<7} {r['round_trips_per_s']:>8.0f} "
                         f"{r['p50_us']:>8.0f} {r['p99_us']:>8.0f} {r['max_us']:>9.0f} "
                         f"{r['ping_cpu_us_per_rt']:>9.0f} {r['lost']:>5}")
        else:
            lines.append(f"{name:<13} {qos:<15} {r.get('status', '?'):<7} "
                         f"{r.get('detail', '')}")
    return '\n'.join(lines)
