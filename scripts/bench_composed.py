#!/usr/bin/env python3
"""The composed graph against separate processes and the in-process loop.

Part of `make bench` (scripts/bench.py prints it); alone: ``bench_composed.py [--duration S]
[--pairs N]``. What it measures: :mod:`cndsc_bench.composed`.
"""

import argparse
import os
import sys
import tempfile
from pathlib import Path

from cndsc_bench.composed import composed_section


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=10.0, help='sim time of each run [s]')
    parser.add_argument('--pairs', type=int, default=2,
                        help='alternating separate / composed pairs per mode (default 2)')
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as scratch, open(os.devnull, 'w') as quiet:
        print(composed_section(Path(scratch), args.duration, args.pairs, quiet))
    return 0


if __name__ == '__main__':
    sys.exit(main())
