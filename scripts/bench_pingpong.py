#!/usr/bin/env python3
"""Raw rclpy ping-pong benchmark between two processes (see :mod:`cndsc_bench.pingpong`).

Usage::

    python scripts/bench_pingpong.py                 # all variants, table
    python scripts/bench_pingpong.py --json          # machine-readable
    python scripts/bench_pingpong.py --variant events --qos best_effort:10
"""

import argparse
import json
import sys

from cndsc_bench.pingpong import (
    DEFAULT_VARIANTS,
    QOS_CHOICES,
    VARIANTS,
    format_table,
    run_pingpong,
)


def main(argv=None):
    """Entry point; exit code 0 when every variant measured 'ok'."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--variant', choices=VARIANTS, action='append')
    parser.add_argument('--qos', action='append', choices=QOS_CHOICES)
    parser.add_argument('--count', type=int, default=5000)
    parser.add_argument('--warmup', type=int, default=500)
    parser.add_argument('--timeout', type=float, default=None)
    parser.add_argument('--echo-variant', choices=VARIANTS,
                        help='executor of the echo side (default: same)')
    parser.add_argument('--json', action='store_true', help='print JSON results')
    args = parser.parse_args(argv)
    if args.count < 1 or args.warmup < 0:
        parser.error('--count must be >= 1 and --warmup >= 0')
    results = []
    for variant in args.variant or DEFAULT_VARIANTS:
        for qos in args.qos or QOS_CHOICES:
            reliability, _, depth = qos.partition(':')
            result = run_pingpong(variant, args.count, reliability=reliability,
                                  depth=int(depth), warmup=args.warmup,
                                  timeout_s=args.timeout, echo_variant=args.echo_variant)
            results.append(result)
            if not args.json:
                print(f'  {variant} {qos}: {result.get("status")}', file=sys.stderr, flush=True)
    print(json.dumps(results, indent=2) if args.json else format_table(results))
    return 0 if all(r.get('status') == 'ok' for r in results) else 1


if __name__ == '__main__':
    sys.exit(main())
