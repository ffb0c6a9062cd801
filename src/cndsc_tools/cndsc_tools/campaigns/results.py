"""A campaign's ``results.csv``: one row per point and seed, appended as each point finishes.

The columns are fixed by the campaign: ``point_id``, ``example``, ``controller``, every other
axis, the values drawn from the campaign's distributions (``drawn.KEY``), ``status``
(:data:`STATUSES`), ``error`` (one line), ``wall_time_s`` (the point's time
on its worker), ``backend``, then every metric of the analysis
(:data:`cndsc_analysis.metrics.METRICS`, per network up to the campaign's largest n), then
:data:`EXTRA_COLUMNS` (saturation, state constraints, step response) and, when its points
run several controllers, :data:`SWITCHING_COLUMNS` (switches, fail-overs, failures). A row
is written and flushed to disk as soon as its point is done, so a killed campaign loses only
the points in flight; a torn last line is dropped when the file is opened again. Values
that are lists are written as JSON; floats as Python's shortest exact repr, so a number read
back is the number computed.
"""

import csv
import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from cndsc_analysis.bag import PathLike
from cndsc_analysis.metrics import METRICS, STEP_METRICS

__all__ = ['STATUSES', 'RESULTS', 'TEXT_COLUMNS', 'EXTRA_COLUMNS', 'SWITCHING_COLUMNS', 'DRAWN',
           'ResultsError',
           'columns', 'metric_columns', 'ResultsFile', 'cell', 'parse_cell', 'parse_row']

#: A row's status: the run completed; the control diverged; a state left its bounds and the
#: run stopped on it (--stop-on-violation); anything else went wrong.
STATUSES = ('ok', 'diverged', 'violated', 'failed')
RESULTS = 'results.csv'
FIXED = ('status', 'error', 'wall_time_s', 'backend')
#: Columns that are text whatever they look like (an id of digits stays an id).
TEXT_COLUMNS = ('point_id', 'controller', 'status', 'error', 'backend')


#: Columns after the metrics: the share of saturated steps (actuator limits), the steps with
#: a state outside its bounds and the first such time [s] (state bounds), the step-response
#: metrics (a step reference); empty where they do not apply.
EXTRA_COLUMNS = ('saturation_fraction', 'violation_steps', 'first_violation_s',
                 *(key for key, _ in STEP_METRICS))


#: Columns of a campaign whose points run several controllers (keys ``switch``, ``shadow``,
#: ``standby``, ``fallback``, ``transfer``), after :data:`EXTRA_COLUMNS`: the scheduled
#: switches done, the fail-overs to the fallback, the controllers that failed or were lost,
#: the largest bump |u(k_s) − u(k_s − 1)| of them and the RMS of e1 after the last.
SWITCHING_COLUMNS = ('switches_done', 'failovers', 'failed_controllers', 'max_bump',
                     'rms_e1_after_last_switch')


#: The prefix of a column of drawn values: ``drawn.plant.x0`` holds the x(0) a row ran with.
DRAWN = 'drawn.'


class ResultsError(ValueError):
    """A results file that does not belong to this campaign (one line)."""


def metric_columns(order: int) -> list[str]:
    """Every metric key of the analysis for plants up to order n, in table order."""
    return [key for metric in METRICS for key, _heading in metric.rows(order)]


def columns(axes: Iterable[str], order: int, drawn: Iterable[str] = (),
            switching: bool = False) -> list[str]:
    """The header of a campaign with swept ``axes`` on plants up to order ``order``, the
    columns ``drawn`` of the values drawn from its distributions (``drawn.KEY``) and, for a
    campaign with several controllers per point (``switching``), :data:`SWITCHING_COLUMNS`."""
    keys = ['example', 'controller'] + [axis for axis in axes
                                        if axis not in ('example', 'controller')]
    return ['point_id', *keys, *drawn, *FIXED, *metric_columns(order), *EXTRA_COLUMNS,
            *(SWITCHING_COLUMNS if switching else ())]


def cell(value: object) -> str:
    """A value as its CSV cell: '' for None, JSON for lists and mappings."""
    if value is None:
        return ''
    if isinstance(value, (list, tuple, dict)):
        return json.dumps(value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def parse_cell(text: str) -> Any:
    """The inverse of :func:`cell` for what it wrote: None, a number, JSON, else the text."""
    if text == '':
        return None
    try:
        return json.loads(text)
    except ValueError:
        try:
            return float(text)  # nan, inf
        except ValueError:
            return text


class ResultsFile:
    """``DIR/results.csv`` of one campaign, opened for resuming and appending.

    Parameters
    ----------
    path : Path
    header : list of str
        The campaign's :func:`columns`; an existing file must have exactly these.

    Raises
    ------
    ResultsError
        An existing file with other columns.
    """

    def __init__(self, path: PathLike, header: Iterable[str]) -> None:
        self.path, self.header = Path(path), list(header)
        self.rows: list[dict[str, str]] = []
        if self.path.exists():
            text = self.path.read_text()
            if text and not text.endswith('\n'):  # killed while writing: drop the torn line
                text = text[:text.rfind('\n') + 1]
                self.path.write_text(text)
            reader = csv.reader(text.splitlines())
            found = next(reader, None)
            if found is not None and found != self.header:
                raise ResultsError(f'{self.path}: its columns are not this campaign\'s (another '
                                   'spec wrote it); choose a new --out')
            self.rows = [dict(zip(self.header, row)) for row in reader if row]
        if not self.rows and (not self.path.exists() or not self.path.read_text()):
            self.path.write_text(','.join(self.header) + '\n')

    @property
    def done(self) -> set[str]:
        """Point ids that have a row."""
        return {row['point_id'] for row in self.rows}

    def append(self, values: Mapping[str, Any]) -> None:
        """Write one row (a mapping column -> value; missing columns stay empty), flushed to
        disk before returning."""
        row = {key: cell(values.get(key)).replace('\n', ' ') for key in self.header}
        with open(self.path, 'a', newline='') as handle:
            csv.writer(handle, lineterminator='\n').writerow([row[k] for k in self.header])
            handle.flush()
            os.fsync(handle.fileno())
        self.rows.append(row)

    def records(self) -> list[dict[str, Any]]:
        """Every row with its cells parsed (:func:`parse_cell`; :data:`TEXT_COLUMNS` kept as
        text, empty as None)."""
        return [parse_row(row) for row in self.rows]


def parse_row(row: Mapping[str, str]) -> dict[str, Any]:
    """A row of text cells parsed as :meth:`ResultsFile.records` does."""
    return {key: (text or None) if key in TEXT_COLUMNS else parse_cell(text)
            for key, text in row.items()}
