#!/usr/bin/env python3
"""Bag tools without ROS: ``info``, ``merge`` and ``cut`` (:mod:`cndsc_analysis.bagtools`).

``info RUN|BAG`` prints what ``ros2 bag info --verbose`` prints, with the sim time span and
the run's provenance line (from its summary.json). ``merge RUN... --out DIR`` writes one bag
with each run's topics under a prefix (its controller name, or ``--prefix``), ``cut BAG --from
T --to T --out DIR`` one with the messages whose header stamp (sim time [s]) lies in [T, T].
Bad input: one line on stderr, exit 2, nothing written.
"""

import argparse
import sys

from cndsc_analysis.bag import BagError
from cndsc_analysis.bagtools import BagToolError, cut, info_text, merge


def parse_args(argv=None):
    """Command-line arguments."""
    parser = argparse.ArgumentParser(
        prog='bag.py', description='Bag tools: info, merge, cut (rosbag2 MCAP bags).')
    commands = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')
    info = commands.add_parser('info', help="a bag's topics, counts, duration, sizes and "
                               "the run's provenance, as ros2 bag info prints them")
    info.add_argument('bag', metavar='RUN|BAG', help='run directory or rosbag2 directory')
    joined = commands.add_parser('merge', help="one bag with each run's topics under a prefix")
    joined.add_argument('runs', nargs='+', metavar='RUN', help='run or rosbag2 directories')
    joined.add_argument('--out', required=True, metavar='DIR', help='bag directory to write')
    joined.add_argument('--prefix', action='append', metavar='NAME',
                        help="topic prefix of each run, in order (repeat it once per run; "
                             "default: each run's controller name)")
    part = commands.add_parser('cut', help='the messages between two sim times')
    part.add_argument('bag', metavar='BAG', help='run directory or rosbag2 directory')
    part.add_argument('--from', dest='start', type=float, required=True, metavar='T',
                      help='first sim time kept [s] (header stamps)')
    part.add_argument('--to', dest='end', type=float, required=True, metavar='T',
                      help='last sim time kept [s] (header stamps)')
    part.add_argument('--out', required=True, metavar='DIR', help='bag directory to write')
    return parser.parse_args(argv)


def main(argv=None):
    """Entry point; returns the exit code."""
    args = parse_args(argv)
    try:
        if args.command == 'info':
            print(info_text(args.bag))
            return 0
        if args.command == 'merge':
            written = merge(args.runs, args.out, args.prefix)
        else:
            written = cut(args.bag, args.start, args.end, args.out)
    except (BagError, BagToolError, OSError) as exc:
        print(f'bag.py {args.command}: error: {exc}', file=sys.stderr)
        return 2
    print(f'wrote {written.path}: {written.messages} messages on {len(written.counts)} topics')
    return 0


if __name__ == '__main__':
    sys.exit(main())
