#!/usr/bin/env python3
"""Run a campaign: a sweep and Monte-Carlo over controllers, examples, gains and disturbances.

SPEC.yaml has ``base:`` (run options and node parameters shared by every point), ``grid:``
(key -> list of values; the points are their product) and ``seeds:`` (a count or a list),
see docs/campaigns.md. Points run on Dask: a local cluster of --workers processes, or the
cluster of --scheduler. Writes DIR/results.csv (one row per point and seed), DIR/report.md
with its figures, DIR/aggregate.csv and, with --verify-on-graph, DIR/verification.csv.
A second call runs only the points without a row. Exit 0 when every point has a row (some
may have diverged or failed); 2 for a bad spec or option (one line, nothing run); 1 when a
point verified on the graph differs from its in-process row.
"""

import sys
from pathlib import Path

from cndsc_tools.campaigns.campaign import CampaignError, run_campaign
from cndsc_tools.cli import (
    COMPOSED_HELP,
    ArgumentParser,
    UsageError,
    add_live_options,
    command_line,
    live_fields,
)


def parse_arguments(argv):
    """The campaign's options."""
    parser = ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('spec', type=Path, metavar='SPEC.yaml', help='the campaign spec')
    parser.add_argument('--out', type=Path, required=True,
                        help='campaign directory (created; an earlier one is resumed)')
    parser.add_argument('--backend', default='inprocess', choices=['inprocess', 'graph'],
                        help='inprocess (the numpy loop, ~15x faster, equal to the lockstep '
                             'graph) or graph (a full node graph per point)')
    parser.add_argument('--workers', type=int, default=None, metavar='N',
                        help='local Dask worker processes, and the most graphs at once per '
                             'machine (default: the CPU count)')
    parser.add_argument('--scheduler', metavar='ADDRESS',
                        help='tcp://HOST:PORT of a running Dask scheduler instead of a local '
                             'cluster')
    parser.add_argument('--verify-on-graph', type=int, default=0, metavar='K',
                        help='re-run K points (chosen reproducibly) on the node graph and '
                             'compare them with their in-process rows, bit for bit')
    parser.add_argument('--composed', action='store_true',
                        help=f'graph runs (--backend graph, --verify-on-graph): {COMPOSED_HELP}')
    parser.add_argument('--quiet', action='store_true', help='no progress bars')
    add_live_options(parser, 'the recorder of each graph run in turn (--backend graph, '
                     '--workers 1)')
    return parser.parse_args(argv)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = parse_arguments(argv)
    except UsageError as error:
        print(f'campaign.py: {error}', file=sys.stderr)
        return 2
    try:
        summary = run_campaign(args.spec, args.out, args.backend, args.workers,
                               args.scheduler, args.verify_on_graph, not args.quiet,
                               command_line(argv), args.composed, live_fields(args))
    except CampaignError as error:
        print(f'campaign.py: {error}', file=sys.stderr)
        return error.exit_code
    statuses = ', '.join(f'{n} {s}' for s, n in summary['statuses'].items())
    verified = ', '.join(f'{n} {v}' for v, n in summary['verified'].items())
    print(f'{summary["points"]} points ({summary["ran"]} run now, in {summary["wall_s"]:.1f} '
          f's): {statuses}' + (f'; verified on the graph: {verified}' if verified else '')
          + f'; report in {summary["report"]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
