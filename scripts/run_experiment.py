#!/usr/bin/env python3
"""Run one experiment on the node graph: plant, reference, controller and recorder as
separate processes over DDS, then stop them cleanly.

Writes DIR/bag/ (rosbag2, MCAP), DIR/summary.json, DIR/run_params.yaml and DIR/logs/.
Exit 0 only when the run completed and every published message is in the bag; 2 for bad
arguments or parameters; 1 when a node failed; 130 / 143 on SIGINT / SIGTERM.
"""

import argparse
import sys
from pathlib import Path

from cndsc_core.plants import EXAMPLES
from cndsc_core.rbf import center_box_line
from cndsc_core.schema import MODES, REFERENCE_PARAMETERS, RUN_PARAMETERS
from cndsc_core.timebase import CONTROL_TIMEOUT_STEPS
from cndsc_tools.cli import (
    COMPOSED_HELP,
    add_disturbance_options,
    add_limit_options,
    add_live_options,
    add_switching_options,
    command_line,
    disturbance_fields,
    limit_fields,
    live_fields,
    switching_fields,
)
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.orchestration import run_experiment
from cndsc_tools.supervision import ExperimentError


def parse_arguments(argv=None):
    """The interface.md arguments (plus a few extensions)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--example', type=int, required=True, choices=sorted(EXAMPLES),
                        help="the paper's example (plant and known g_i)")
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument('--controller', metavar='SPEC',
                       help='controller to run: dsc_pe, dsc_classic, an installed plugin\'s '
                            'name, PATH.py:CLASS or module:CLASS')
    which.add_argument('--controller-command', metavar="'CMD ...'",
                       help='run this command as the controller role instead (any node that '
                            'speaks the topic contract, in the run\'s ROS domain)')
    parser.add_argument('--duration', type=float, required=True, help='simulated time [s]')
    parser.add_argument('--rate', type=float, default=1000.0, help='step rate [Hz] (1000)')
    parser.add_argument('--mode', default=RUN_PARAMETERS['mode'].default, choices=MODES,
                        help='lockstep (deterministic, on sim time) or realtime')
    parser.add_argument('--params', type=Path, nargs='+', default=[], metavar='FILE.yaml',
                        help='ROS parameter files applied after the presets')
    parser.add_argument('--reference', default=REFERENCE_PARAMETERS['kind'].default,
                        choices=REFERENCE_PARAMETERS['kind'].choices,
                        help='reference preset (sine: the paper\'s y_r = sin t)')
    parser.add_argument('--out', type=Path, required=True, help='run directory to create')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing --out')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID (default: a free one, held for the run)')
    parser.add_argument('--step-timeout', type=float, default=5.0,
                        help='wall seconds a node waits for a message of the current step')
    parser.add_argument('--clock-period-steps', type=int, default=None, metavar='P',
                        help='the plant publishes /clock every P steps (default 1; in '
                        'realtime mode 10): each /clock costs three deliveries')
    parser.add_argument('--realtime-priority', type=int, default=None, metavar='PRIO',
                        help='SCHED_FIFO priority 1-99 of plant, reference and controller, 0 = '
                        'normal scheduling (default 0; in realtime mode 80 where the OS '
                        'allows SCHED_FIFO, else 0, as summary.json says)')
    parser.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                        help='step 0 also waits until N subscriptions outside the graph (a '
                        'viewer, a recorder on another host) have matched /plant/state '
                        '(default 0)')
    parser.add_argument('--control-timeout-steps', type=int, default=CONTROL_TIMEOUT_STEPS,
                        metavar='N', help='real time: stop the run (exit 1) when the control '
                        'applied at a tick is older than N periods, 0 = no watchdog '
                        f'(default {CONTROL_TIMEOUT_STEPS})')
    parser.add_argument('--composed', action='store_true', help=COMPOSED_HELP)
    add_disturbance_options(parser)
    add_limit_options(parser)
    add_switching_options(parser)
    add_live_options(parser)
    hosts = parser.add_argument_group('across hosts (docs/robot.md)')
    hosts.add_argument('--prefix', action='append', default=[], metavar='ROLE=CMD',
                       help="put CMD in front of ROLE's command line (repeatable), e.g. "
                       "'controller=ssh robot' or 'controller=ip netns exec hostb'")
    hosts.add_argument('--peers', default='', metavar='IP[,IP...]',
                       help='static DDS peers (ROS_STATIC_PEERS); with them the run talks '
                       'UDPv4 only')
    hosts.add_argument('--discovery', default='localhost', metavar='localhost|subnet',
                       help='ROS_AUTOMATIC_DISCOVERY_RANGE (default localhost); subnet '
                       'talks UDPv4 only')
    return parser.parse_args(argv)


def main(argv=None):
    args = parse_arguments(argv)
    spec = ExperimentSpec(example=args.example, controller=args.controller,
                          duration=args.duration, out=args.out, rate=args.rate, mode=args.mode,
                          params=args.params, overwrite=args.overwrite,
                          domain_id=args.domain_id, reference=args.reference,
                          step_timeout=args.step_timeout,
                          clock_period_steps=args.clock_period_steps,
                          realtime_priority=args.realtime_priority,
                          wait_for_subscribers=args.wait_for_subscribers,
                          control_timeout_steps=args.control_timeout_steps,
                          controller_command=args.controller_command,
                          argv=command_line(sys.argv[1:] if argv is None else argv),
                          prefixes=tuple(args.prefix), peers=args.peers,
                          discovery=args.discovery, composed=args.composed,
                          **disturbance_fields(args), **limit_fields(args),
                          **switching_fields(args), **live_fields(args))
    try:
        summary = run_experiment(spec)
    except ExperimentError as error:
        print(f'run_experiment.py: {error}', file=sys.stderr)
        return error.exit_code
    late = summary['max_abs_e1_after_1s']
    late = 'n/a (run shorter than 1 s)' if late is None else f'{late:.3e}'
    print(f'{summary["controller"]} on {summary["plant"]}: {summary["steps"]} steps '
          f'in {summary["wall_time_s"]:.2f} s ({summary["steps_per_s"]:.0f} steps/s), '
          f'RMS e1 = {summary["rms_e1"]:.3e}, max |e1| after 1 s = {late}; '
          f'bag and summary in {args.out}')
    for event in summary.get('controllers', {}).get('switches', []):
        bump = event.get('bump')
        print(f'switch at step {event["step"]} (t = {event["time_s"]:.6f} s): {event["from"]} '
              f'→ {event["to"]} ({event["cause"]}, transfer {event["transfer"]}), bump |Δu| = '
              + ('n/a' if bump is None else f'{bump:.4g}'))
    if summary['center_box']:
        print('warning: the states left the RBF center box (f̂ cannot follow there): '
              + center_box_line(summary['center_box']), file=sys.stderr)
    if summary['mode'] == 'realtime':
        print(f'real time: fresh control {100 * summary["fresh_control_ratio"]:.2f} %, '
              f'{summary["stale_steps"]} stale steps, latency p50 / p99 / max '
              f'{summary["latency_p50_us"]:.0f} / {summary["latency_p99_us"]:.0f} / '
              f'{summary["latency_max_us"]:.0f} µs, jitter p99 {summary["jitter_p99_us"]:.0f} '
              f'µs, {summary["overruns"]} overruns; /clock every '
              f'{summary["clock_period_steps"]} steps, realtime_priority '
              f'{summary["realtime_priority"]} ({summary["realtime_priority_reason"]})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
