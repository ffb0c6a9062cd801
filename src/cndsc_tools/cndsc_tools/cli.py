"""What the command-line tools share: one-line usage errors and the command as it was run."""

import argparse
import os
import shlex
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from cndsc_core import actuator
from cndsc_core.disturbances import PARAMETER_NAMES
from cndsc_core.live import add_live_options

__all__ = ['UsageError', 'ArgumentParser', 'command_line', 'add_disturbance_options',
           'disturbance_fields', 'add_limit_options', 'limit_fields', 'add_switching_options',
           'switching_fields', 'add_live_options', 'live_fields', 'COMPOSED_HELP']

#: ``--composed`` of run_experiment.py, ab_compare.py and campaign.py (docs/graph.md).
COMPOSED_HELP = ('plant, reference, controller and recorder as separate nodes in one '
                 'container process (an external --controller-command stays its own): '
                 'in-process DDS delivery, lockstep bit for bit as separate processes')


class UsageError(Exception):
    """A bad argument: the tool prints one line and exits with 2."""


class ArgumentParser(argparse.ArgumentParser):
    """An argparse parser whose errors raise :class:`UsageError` instead of exiting, so the
    tool prints them in its own one-line form."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


def command_line(argv: Sequence[str]) -> str:
    """The exact command (interpreter, script, ``argv``), shell-quoted."""
    return shlex.join([os.path.relpath(sys.executable), sys.argv[0], *argv])


def _number_list(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(item) for item in text.split(','))
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected S[,S...], numbers (got {text!r})') from None


def add_disturbance_options(parser: argparse.ArgumentParser) -> None:
    """The disturbance options of ``run_experiment.py`` and ``ab_compare.py``
    (:mod:`cndsc_core.disturbances`); their values are checked by the run."""
    group = parser.add_argument_group('disturbances (seeded; docs/disturbances.md)')
    group.add_argument('--noise-std', type=_number_list, default=(0.0,), metavar='S[,S...]',
                       help='measurement noise σ on what the controller receives, one value '
                       'or one per state (default 0)')
    group.add_argument('--input-disturbance', action='append', default=[], metavar='SPEC',
                       help='added to u, repeatable (summed): step:amplitude=A,time=T, '
                       'sine:amplitude=A,frequency=W, noise:std=S[,cutoff=F], '
                       'impulse:amplitude=A,time=T')
    group.add_argument('--delay-steps', type=int, default=0, metavar='D',
                       help='the state reaches the controller D steps late (default 0)')
    group.add_argument('--control-delay-steps', type=int, default=0, metavar='D',
                       help='the control reaches the plant D steps late (default 0)')
    group.add_argument('--drop-prob', type=float, default=0.0, metavar='P',
                       help='probability in [0, 1) that a step\'s state is dropped')
    group.add_argument('--control-drop-prob', type=float, default=0.0, metavar='P',
                       help='probability in [0, 1) that a step\'s control is dropped')
    group.add_argument('--seed', type=int, default=0, metavar='N',
                       help='seed of every disturbance draw (default 0)')


def disturbance_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The ExperimentSpec fields of the options of :func:`add_disturbance_options`."""
    return {name: tuple(value) if isinstance(value, list) else value
            for name, value in ((name, getattr(args, name)) for name in PARAMETER_NAMES)}


def add_limit_options(parser: argparse.ArgumentParser) -> None:
    """The actuator and state-constraint options of ``run_experiment.py`` and
    ``ab_compare.py`` (:mod:`cndsc_core.actuator`); their values are checked by the run."""
    group = parser.add_argument_group('actuator limits and state constraints (docs/limits.md)')
    group.add_argument('--u-max', type=float, default=None, metavar='U',
                       help='actuator saturation |u| <= U, after the rate limit and the lag '
                       '(default: none)')
    group.add_argument('--u-rate-max', type=float, default=None, metavar='R',
                       help='actuator rate limit |du/dt| <= R [1/s] (default: none)')
    group.add_argument('--actuator-lag', type=float, default=None, metavar='TAU',
                       help='first-order actuator lag, time constant TAU [s] (default: none)')
    group.add_argument('--state-bounds', default='', metavar='x1=LO:HI[,...]',
                       help='state constraints, a box per state; violations are counted in '
                       'summary.json')
    group.add_argument('--stop-on-violation', action='store_true',
                       help='end the run at the first state outside its bounds (exit 1, '
                       'status violated)')


def limit_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The ExperimentSpec fields of the options of :func:`add_limit_options`."""
    return {name: getattr(args, name) for name in actuator.PARAMETER_NAMES}


def add_switching_options(parser: argparse.ArgumentParser) -> None:
    """The options of several controllers in one run (:mod:`cndsc_core.switching`); their
    values are checked by the run."""
    group = parser.add_argument_group('several controllers in one run (docs/controllers.md, '
                                      '"Live switching and shadows")')
    group.add_argument('--standby', action='append', default=[], metavar='[NAME=]SPEC',
                       help='a controller configured beside the active one, fed once a switch '
                       'activates it (repeatable; NAME tells two of one kind apart)')
    group.add_argument('--shadow', action='append', default=[], metavar='[NAME=]SPEC',
                       help='a controller fed every step on the same measurements, its '
                       'commands recorded on /shadow/NAME/control, never applied (repeatable)')
    group.add_argument('--fallback', default=None, metavar='[NAME=]SPEC',
                       help='fed every step; takes over the step on which the commanding '
                       'controller fails (raises, non-finite u, dies, or goes stale)')
    group.add_argument('--switch', action='append', default=[], metavar='T=NAME',
                       help='switch to NAME at T s of sim time (on the step grid; repeatable)')
    group.add_argument('--transfer', default='none', metavar='none|warm|blend:T',
                       help='hand-over at a switch: none (the incoming starts from its initial '
                       'state), warm (to a shadow only), blend:T (u ramps over T s; default '
                       'none)')


def switching_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The ExperimentSpec fields of the options of :func:`add_switching_options`."""
    return {'standby': tuple(args.standby), 'shadows': tuple(args.shadow),
            'fallback': args.fallback, 'switches': tuple(args.switch),
            'transfer': args.transfer}


def live_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The ExperimentSpec fields of the options of :func:`add_live_options`."""
    return {'live': args.live, 'live_rate': args.live_rate, 'live_wait': args.live_wait}
