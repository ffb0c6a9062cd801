"""A campaign's spec: the base run, the grid whose product gives the points, the seeds.

The YAML file has three keys::

    base:                       # one value per key, shared by every point
      duration: 20
      rate: 1000
      controller.sigma_scale: 1.0
    grid:                       # key -> list of values; the points are their product
      example: [1, 2, 3]
      controller: [dsc_pe, dsc_classic]
    seeds: 10                   # Monte-Carlo: a count (seeds 0..9) or a list of seeds

A key is either a run option, named as ``run_experiment.py`` names it (:data:`RUN_OPTIONS`,
the disturbance options :data:`DISTURBANCE_OPTIONS` and the actuator limits and state
constraints :data:`LIMIT_OPTIONS`: ``u_max``, ``state_bounds``, ...), or a node parameter
``NODE.NAME``: ``plant.x0``, ``reference.amplitude``, ``controller.sigma_scale`` (the
section of whichever controller runs), or ``dsc_pe.beta`` (only where that controller
runs). Several controllers per point: ``shadow``, ``standby`` (each ``[NAME=]SPEC`` or a
list of them), ``fallback`` (``[NAME=]SPEC``), ``switch`` (``T=NAME`` or a list) and
``transfer`` (``none``, ``warm``, ``blend:T``), run_experiment.py's ``--shadow`` ...
(:data:`SWITCHING_OPTIONS`); ``NAME.PARAM`` sets a parameter of such a controller.
``seeds:`` sets the option ``seed``. A node parameter's value may be a distribution,
``{uniform: [low, high]}`` or ``{normal: [mean, std]}`` (per state: a list of pairs), drawn
per point from its seed and the key (:mod:`cndsc_tools.campaigns.draws`); the drawn values
are columns ``drawn.KEY`` of results.csv.

Every point is checked before anything runs, as the run itself would check it (the
ExperimentSpec's checks, then the nodes' parameter checks of :mod:`cndsc_tools.inprocess`):
a bad spec raises :class:`SpecError`, one line naming the key. No rclpy import.
"""

import dataclasses
import hashlib
import itertools
import json
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeGuard

import yaml

from cndsc_analysis.bag import PathLike
from cndsc_core import actuator, registry
from cndsc_core.controllers import ControllerError
from cndsc_core.disturbances import PARAMETER_NAMES
from cndsc_core.schema import (
    KIND_PARAMETERS,
    PLANT_PARAMETERS,
    REFERENCE_PARAMETERS,
    RUN_PARAMETERS,
    Parameter,
)
from cndsc_tools.campaigns.draws import (
    DistributionError,
    check_distribution,
    draw,
    is_distribution,
)
from cndsc_tools.experiment import ExperimentSpec, member_spec
from cndsc_tools.inprocess import build_loop
from cndsc_tools.presets import write_params_file
from cndsc_tools.supervision import ExperimentError

__all__ = ['SpecError', 'RUN_OPTIONS', 'DISTURBANCE_OPTIONS', 'SWITCHING_OPTIONS', 'OPTIONS',
           'Point',
           'Campaign', 'load_campaign', 'parse_campaign']

#: Run options a spec may set (run_experiment.py's names, without the dashes).
RUN_OPTIONS = ('example', 'controller', 'duration', 'rate', 'reference', 'params',
               'step_timeout')
#: Disturbance options (ExperimentSpec's fields of the same names; the plant parameters the
#: run sets from them).
DISTURBANCE_OPTIONS = PARAMETER_NAMES
#: Actuator limits and state constraints (ExperimentSpec's fields of the same names).
LIMIT_OPTIONS = actuator.PARAMETER_NAMES
#: Several controllers per point: key → the ExperimentSpec field it sets (run_experiment.py's
#: ``--shadow``, ``--standby``, ``--fallback``, ``--switch``, ``--transfer``).
SWITCHING_OPTIONS = {'shadow': 'shadows', 'standby': 'standby', 'fallback': 'fallback',
                     'switch': 'switches', 'transfer': 'transfer'}
#: The keys of :data:`SWITCHING_OPTIONS` that take one entry or a list of them.
LIST_OPTIONS = ('shadow', 'standby', 'switch')
#: Every run option a spec may set.
OPTIONS = RUN_OPTIONS + DISTURBANCE_OPTIONS + LIMIT_OPTIONS + tuple(SWITCHING_OPTIONS)
#: Node sections of ``NODE.NAME`` keys besides a controller's own name.
NODE_PREFIXES = ('plant', 'reference', 'controller')
#: Node parameters the run itself sets: the option to use instead.
SET_BY_THE_RUN = {'rate': 'rate', 'duration': 'duration', 'kind': 'reference',
                  'controller': 'controller'}
REQUIRED = ('example', 'controller', 'duration')


def _typed(parameter: Parameter, what: str) -> tuple[type | tuple[type, ...], str]:
    """The Python types a key of ``parameter``'s must have (a float's: any number), and
    ``what`` it is."""
    kind = type(parameter.default)
    return ((int, float) if kind is float else kind), what


#: What each basic run option's value must be (the types of the node parameters they set).
OPTION_TYPES = {'example': _typed(PLANT_PARAMETERS['example'], 'a whole number'),
                'controller': (str, 'a controller spec'),
                'duration': _typed(RUN_PARAMETERS['duration'], 'a number [s]'),
                'rate': _typed(RUN_PARAMETERS['rate'], 'a number [Hz]'),
                'reference': _typed(REFERENCE_PARAMETERS['kind'], 'a reference preset name'),
                'step_timeout': _typed(RUN_PARAMETERS['step_timeout'], 'a number [s]')}


class SpecError(ValueError):
    """A bad campaign spec; the message is one line naming the key."""


@dataclass(frozen=True)
class Point:
    """One run of a campaign.

    Attributes
    ----------
    axes : dict
        Grid key -> this point's value (``seed`` included with ``seeds:``).
    settings : dict
        Every key's value: the base updated by ``axes``.
    """

    axes: dict[str, Any]
    settings: dict[str, Any]

    @property
    def point_id(self) -> str:
        """A stable id of the axis values (12 hex digits): results are kept by it."""
        text = json.dumps(self.axes, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    @property
    def seed(self) -> int:
        """The seed of the point's draws and disturbances (0 when none is set)."""
        return self.settings.get('seed', 0)

    def drawn(self) -> dict[str, Any]:
        """Key -> the value drawn for each key whose setting is a distribution."""
        return {key: draw(value, self.seed, key) for key, value in self.settings.items()
                if is_distribution(value)}

    def resolved(self) -> dict[str, Any]:
        """The settings with each distribution replaced by its drawn value."""
        return {**self.settings, **self.drawn()}

    @property
    def controller_name(self) -> str:
        """The node name of the point's controller."""
        return registry.resolve(self.settings['controller']).name

    def members(self) -> dict[str, str]:
        """Node name → spec of each other controller of the point (its ``shadow``,
        ``standby`` and ``fallback`` entries; one whose spec does not resolve is left out
        here, the run's checks name it)."""
        return dict(_member_entries(self.settings))

    def sections(self) -> dict[str, dict[str, Any]]:
        """``{node: {name: value}}`` of the point's node parameters, each value in the type
        its node declares (an integer where a double is declared becomes a double; one
        value where a list is declared becomes a one-value list)."""
        name = self.controller_name
        declared = {p.name: p.default for p in registry.resolve(
            self.settings['controller']).parameters}
        tables = {'plant': {k: d.default for k, d in PLANT_PARAMETERS.items()},
                  'reference': {k: d.default for k, d in REFERENCE_PARAMETERS.items()},
                  'controller': declared, name: declared}
        for member, spec in self.members().items():
            tables.setdefault(member, {p.name: p.default
                                       for p in registry.resolve(spec).parameters})
        sections: dict[str, dict[str, Any]] = {}
        for key, value in self.resolved().items():
            node, dot, parameter = key.partition('.')
            if not dot or node not in tables:
                continue
            section = name if node in ('controller', name) else node
            default = tables[node].get(parameter)
            sections.setdefault(section, {})[parameter] = _as_declared(value, default)
        return sections

    def experiment(self, out: PathLike, params_file: PathLike) -> ExperimentSpec:
        """The ExperimentSpec of this point, its node parameters in ``params_file`` (written
        here when there are any), after the base's own ``params`` files."""
        options = {SWITCHING_OPTIONS.get(k, k): v for k, v in self.resolved().items()
                   if '.' not in k}
        params = [Path(p) for p in options.pop('params', [])]
        sections = self.sections()
        if sections:
            write_params_file(params_file, sections)
            params.append(Path(params_file))
        defaults = {f.name: f.default for f in dataclasses.fields(ExperimentSpec)}
        for key, value in options.items():
            if isinstance(defaults.get(key), float) and _is_int(value):
                options[key] = float(value)
            elif isinstance(defaults.get(key), tuple):  # one value stands for a list of one
                options[key] = tuple(value) if isinstance(value, list) else (value,)
        return ExperimentSpec(out=Path(out), params=params, **options)


def _entries(value: Any) -> list[Any]:
    """One entry or a list of them, as a list (None: none)."""
    return [] if value is None else list(value) if isinstance(value, list) else [value]


def _member_entries(settings: Mapping[str, Any]) -> list[tuple[str, str]]:
    """(node name, spec) of each ``shadow``, ``standby`` and ``fallback`` entry of
    ``settings`` (``[NAME=]SPEC``: NAME, else the spec's own name) that resolves."""
    out = []
    for key in ('shadow', 'standby', 'fallback'):
        for entry in _entries(settings.get(key)):
            if not isinstance(entry, str):
                continue
            try:
                name, _ = member_spec(entry)
            except ControllerError:
                continue
            out.append((name, entry.rpartition('=')[2]))
    return out


def _as_declared(value: Any, default: object) -> Any:
    """``value`` in the ROS type of ``default`` where that is what the user meant."""
    if isinstance(default, list):
        items = value if isinstance(value, list) else [value]
        floats = bool(default) and isinstance(default[0], float)
        return [float(v) if floats and _is_int(v) else v for v in items]
    if isinstance(default, float) and _is_int(value):
        return float(value)
    return value


def _is_int(value: object) -> TypeGuard[int]:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass
class Campaign:
    """A parsed campaign.

    Attributes
    ----------
    source : str
        Where the spec came from (for messages).
    base : dict
    grid : dict
        key -> list of values, in the file's order.
    seeds : list of int or None
    """

    source: str
    base: dict[str, Any]
    grid: dict[str, list[Any]]
    seeds: list[int] | None

    @property
    def switching(self) -> bool:
        """Whether some point runs several controllers (a key of :data:`SWITCHING_OPTIONS`
        set): results.csv then has the switching columns."""
        return any(key in SWITCHING_OPTIONS for key in (*self.base, *self.grid))

    @property
    def drawn_keys(self) -> list[str]:
        """The keys with a distribution, in base or among their grid values."""
        keys = [k for k, v in self.base.items() if is_distribution(v)]
        return keys + [k for k, values in self.grid.items()
                       if any(is_distribution(v) for v in values)]

    @property
    def axes(self) -> list[str]:
        """The swept keys: the grid's, then ``seed`` with ``seeds:``."""
        return list(self.grid) + (['seed'] if self.seeds is not None else [])

    def points(self) -> list[Point]:
        """Every point: the grid's product (first key slowest), times the seeds."""
        grids = dict(self.grid)
        if self.seeds is not None:
            grids['seed'] = self.seeds
        points = []
        for values in itertools.product(*grids.values()):
            axes = dict(zip(grids, values))
            points.append(Point(axes, {**self.base, **axes}))
        return points

    def identity(self) -> dict[str, Any]:
        """What must stay the same for a results directory to be resumed: the base."""
        return json.loads(json.dumps(self.base, sort_keys=True, default=str))


def load_campaign(path: PathLike) -> Campaign:
    """Read and check the spec file ``path``; raises SpecError (one line)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as error:
        raise SpecError(f'{path}: cannot read: {error.strerror}') from None
    except yaml.YAMLError as error:
        mark = getattr(error, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark else ''
        raise SpecError(f'{path}: not valid YAML{where}') from None
    return parse_campaign(data, str(path), path.parent)


def _check_key(source: str, where: str, key: str, options: Sequence[str]) -> None:
    node, dot, parameter = key.partition('.')
    if not dot:
        if key not in options:
            raise SpecError(f'{source}: {where}.{key}: unknown key; run options: '
                            f'{", ".join(options)}; node parameters: plant.NAME, '
                            'reference.NAME, controller.NAME or <controller>.NAME')
        return
    if not parameter:
        raise SpecError(f'{source}: {where}.{key}: needs a parameter name after the dot')
    if parameter in SET_BY_THE_RUN and node in NODE_PREFIXES:
        raise SpecError(f'{source}: {where}.{key}: set by the run; use the key '
                        f'{SET_BY_THE_RUN[parameter]}')
    if node == 'plant' and parameter in DISTURBANCE_OPTIONS + LIMIT_OPTIONS:
        raise SpecError(f'{source}: {where}.{key}: set by the run; use the key {parameter}')
    table = {'plant': PLANT_PARAMETERS, 'reference': REFERENCE_PARAMETERS}.get(node)
    if table is not None and parameter not in table:
        raise SpecError(f'{source}: {where}.{key}: not a parameter of the {node} node '
                        f'(known: {", ".join(k for k in table if k not in SET_BY_THE_RUN)})')


def parse_campaign(data: object, source: str = 'spec', root: Path = Path('.')) -> Campaign:
    """Check a spec's data (the parsed YAML) and every point it gives.

    Parameters
    ----------
    data : object
        The YAML document.
    source : str
        Named in messages.
    root : Path
        Relative ``params`` files are taken from here (the spec file's directory).

    Returns
    -------
    Campaign

    Raises
    ------
    SpecError
        One line naming the key: an unknown key, an empty list, a value the run would
        refuse.
    """
    if not isinstance(data, dict):
        raise SpecError(f'{source}: expected a mapping with base:, grid: and seeds:')
    unknown = sorted(set(data) - {'base', 'grid', 'seeds'})
    if unknown:
        raise SpecError(f'{source}: {unknown[0]}: unknown key (a spec has base:, grid: and '
                        'seeds:)')
    base, grid = data.get('base') or {}, data.get('grid') or {}
    options = OPTIONS
    for where, mapping in (('base', base), ('grid', grid)):
        if not isinstance(mapping, dict):
            raise SpecError(f'{source}: {where}: must be a mapping of keys to values')
        for key in mapping:
            _check_key(source, where, str(key), options)
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise SpecError(f'{source}: grid.{key}: must be a non-empty list of values')
        if key in base:
            raise SpecError(f'{source}: grid.{key}: also in base; give it in one place')
    for where, key, value in [('base', k, v) for k, v in base.items()] + [
            ('grid', k, v) for k, values in grid.items() for v in values]:
        if not is_distribution(value):
            continue
        if '.' not in str(key):
            raise SpecError(f'{source}: {where}.{key}: a distribution may stand only for a '
                            'node parameter (NODE.NAME)')
        try:
            check_distribution(value)
        except DistributionError as error:
            raise SpecError(f'{source}: {where}.{key}: {error}') from None
    if 'params' in grid:
        raise SpecError(f'{source}: grid.params: give parameter files in base (sweep node '
                        'parameters as NODE.NAME keys)')
    if 'params' in base:
        files = base['params'] if isinstance(base['params'], list) else [base['params']]
        base = {**base, 'params': [str((root / str(p)).resolve()) for p in files]}
    seeds = _seeds(source, data.get('seeds'), base, grid, options)
    for key in REQUIRED:
        if key not in base and key not in grid:
            raise SpecError(f'{source}: {key}: required, in base or grid')
    campaign = Campaign(source, base, grid, seeds)
    for point in campaign.points():
        _check_point(campaign, point)
    return campaign


def _seeds(source: str, seeds: object, base: Mapping[str, Any], grid: Mapping[str, Any],
           options: Sequence[str]) -> list[int] | None:
    if seeds is None:
        return None
    if 'seed' in base or 'seed' in grid:
        raise SpecError(f'{source}: seeds: seed is also in {"base" if "seed" in base else "grid"}'
                        '; give it in one place')
    if _is_int(seeds):
        if seeds < 1:
            raise SpecError(f'{source}: seeds: a count must be >= 1 (got {seeds})')
        return list(range(seeds))
    if not isinstance(seeds, list) or not seeds:
        raise SpecError(f'{source}: seeds: must be a count or a non-empty list of seeds')
    bad = [s for s in seeds if not _is_int(s) or s < 0]
    if bad:
        raise SpecError(f'{source}: seeds: each must be a whole number >= 0 (got {bad[0]!r})')
    if len(set(seeds)) != len(seeds):
        raise SpecError(f'{source}: seeds: listed twice: {seeds}')
    return list(seeds)


def _where(campaign: Campaign, key: str) -> str:
    return f'grid.{key}' if key in campaign.grid else f'base.{key}'


def _blame(campaign: Campaign, point: Point, message: str) -> str:
    """The key of ``point`` an error message is about (its parameter name, or the option
    of a ``--option:`` message); the point's axes when none matches."""
    node_part, _, rest = message.partition(': ')
    parameter = rest.split(':')[0].split('[')[0]
    option = node_part.removeprefix('--').replace('-', '_')
    for key in point.settings:
        node, dot, name = key.partition('.')
        if (dot and name == parameter) or (not dot and key in (option, parameter)):
            return f'{_where(campaign, key)} = {point.settings[key]!r}'
    return f'the point {json.dumps(point.axes, default=str)}'


def _check_point(campaign: Campaign, point: Point) -> None:
    """Raise SpecError for what the run of ``point`` would refuse."""
    source = campaign.source
    for key, (kind, what) in OPTION_TYPES.items():
        value = point.settings.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, kind)):
            raise SpecError(f'{source}: {_where(campaign, key)} = {value!r}: must be {what}')
    for key in SWITCHING_OPTIONS:
        value = point.settings.get(key)
        entries = _entries(value) if key in LIST_OPTIONS else [value]
        if key not in point.settings or (key == 'fallback' and value is None):
            continue
        if not all(isinstance(e, str) and e for e in entries):
            what = {'switch': 'T=NAME (T in s of sim time)', 'transfer': 'none, warm or blend:T'
                    }.get(key, '[NAME=]SPEC')
            raise SpecError(f'{source}: {_where(campaign, key)} = {value!r}: must be {what}'
                            + (' or a list of them' if key in LIST_OPTIONS else ''))
    if point.settings.get('reference', 'sine') not in KIND_PARAMETERS:
        raise SpecError(f'{source}: {_where(campaign, "reference")} = '
                        f'{point.settings["reference"]!r}: must be one of '
                        f'{", ".join(KIND_PARAMETERS)}')
    try:
        name = point.controller_name
    except (ControllerError, TypeError) as error:
        raise SpecError(f'{source}: {_where(campaign, "controller")}: {error}') from None
    declared = {name: {p.name for p in registry.resolve(point.settings['controller']).parameters}}
    declared.update({member: {p.name for p in registry.resolve(spec).parameters}
                     for member, spec in point.members().items() if member != name})
    for key in point.settings:
        node, dot, parameter = key.partition('.')
        if not dot or node in ('plant', 'reference'):
            continue
        node = name if node == 'controller' else node
        if node not in declared and not _names_a_controller(campaign, node):
            raise SpecError(f'{source}: {_where(campaign, key)}: {node} is neither plant, '
                            'reference, controller nor a controller of this campaign')
        if node in declared and parameter not in declared[node]:
            raise SpecError(f'{source}: {_where(campaign, key)}: {node} has no parameter '
                            f'{parameter} (its parameters: {", ".join(sorted(declared[node]))})')
    with tempfile.TemporaryDirectory(prefix='cndsc-campaign-check-') as tmp:
        try:
            spec = point.experiment(Path(tmp) / 'run', Path(tmp) / 'point.yaml')
        except (TypeError, ValueError) as error:  # a value ExperimentSpec cannot take
            raise SpecError(f'{source}: {_blame(campaign, point, str(error))}: {error}') from None
        try:
            build_loop(spec.resolve())
        except ExperimentError as error:
            raise SpecError(f'{source}: {_blame(campaign, point, str(error))}: '
                            f'{error}') from None
        except (TypeError, ValueError) as error:
            raise SpecError(f'{source}: the point {json.dumps(point.axes, default=str)}: '
                            f'{error}') from None


def _names_a_controller(campaign: Campaign, node: str) -> bool:
    """Whether some point's controller, or one of its other controllers (shadow, standby,
    fallback), is named ``node``."""
    specs = campaign.grid.get('controller', [campaign.base.get('controller')])
    names = set()
    for spec in specs:
        try:
            names.add(registry.resolve(spec).name)
        except ControllerError:
            continue
    for key in ('shadow', 'standby', 'fallback'):
        values = campaign.grid.get(key, [campaign.base.get(key)])
        names.update(name for value in values for name, _ in _member_entries({key: value}))
    return node in names
