#!/usr/bin/env python3
"""Benchmarks of `make bench`: printed tables, nothing asserted (:mod:`cndsc_bench.suite`)."""

import argparse
import sys
from pathlib import Path

from cndsc_bench.suite import run_suite

EXAMPLES_DIR = Path(__file__).resolve().parents[1] / 'examples'


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=10.0,
                        help='sim time of the graph runs [s]')
    parser.add_argument('--round-trips', type=int, default=5000, help='ping-pong count')
    parser.add_argument('--load-runs', type=int, default=5,
                        help='real-time runs per (load, layout, rate) of the load harness')
    args = parser.parse_args(argv)
    run_suite(args.duration, args.round_trips, args.load_runs, EXAMPLES_DIR)
    return 0


if __name__ == '__main__':
    sys.exit(main())
