#!/usr/bin/env python3
"""DSC-PE vs DSC-CLASSIC in-process (no ROS): the sampled loop on the paper's examples.

Prints a Markdown table example × method → RMS e1, max |e1| after 1 s, and the PE/CLASSIC
ratio. The same numpy core runs inside the node graph.
"""

import argparse
import sys

from cndsc_core.builders import build_controller, build_plant
from cndsc_core.checks import ParameterError
from cndsc_core.reference import Sine
from cndsc_core.simulate import simulate_sampled, tracking_metrics


def compare(examples, duration, rate):
    """Rows (example, method, rms_e1, max_abs_e1_after_1s) of the sampled loop."""
    rows = []
    for example in examples:
        for kind in ('dsc_pe', 'dsc_classic'):
            plant = build_plant(example)
            run = simulate_sampled(plant, build_controller(kind, plant), Sine(), duration,
                                   1.0 / rate)
            rows.append((example, kind, tracking_metrics(run.t, run.e1)))
    return rows


def markdown(rows):
    """The comparison table as Markdown."""
    lines = ['| example | method | RMS e1 | max abs e1 after 1 s | RMS e1 PE/CLASSIC |',
             '|---|---|---|---|---|']
    by_key = {(example, kind): m for example, kind, m in rows}
    for example, kind, m in rows:
        ratio = m['rms_e1'] / by_key[(example, 'dsc_classic')]['rms_e1']
        late = m['max_abs_e1_after_1s']
        lines.append(f'| {example} | {kind} | {m["rms_e1"]:.3e} | '
                     f'{"–" if late is None else f"{late:.3e}"} | {ratio:.3f} |')
    return '\n'.join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--example', default='all', choices=['1', '2', '3', 'all'],
                        help='paper example (default: all three)')
    parser.add_argument('--duration', type=float, default=20.0, help='run length [s]')
    parser.add_argument('--rate', type=float, default=1000.0, help='sample rate [Hz]')
    args = parser.parse_args(argv)
    examples = (1, 2, 3) if args.example == 'all' else (int(args.example),)
    try:
        rows = compare(examples, args.duration, args.rate)
    except ParameterError as error:
        print(f'inprocess_compare.py: {error}', file=sys.stderr)
        return 2
    print(f'In-process sampled loop, y_r = sin t, {args.duration:g} s at {args.rate:g} Hz\n')
    print(markdown(rows))
    return 0


if __name__ == '__main__':
    sys.exit(main())
