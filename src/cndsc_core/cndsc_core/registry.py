"""Where controllers come from: the built-in kinds, installed plugins, and specs of files.

A controller *spec* is one of

- a registered name: a built-in kind (``dsc_pe``, ``dsc_classic``) or the name of a Python
  entry point in the group :data:`ENTRY_POINT_GROUP` (``pyproject.toml``:
  ``[project.entry-points."cndsc.controllers"] my_law = "my_pkg.laws:MyLaw"``);
- ``PATH.py:CLASS``: a class in a Python file (loaded as a module of its own);
- ``module:CLASS``: a class in an importable module.

Whatever the spec names is a *factory*: called as ``factory(order=n, **values)`` it returns a
controller keeping :mod:`cndsc_core.controllers`' protocol; its ``PARAMETERS`` (a sequence of
:class:`~cndsc_core.controllers.Parameter`, mappings or ``(name, default[, description[,
bounds]])`` tuples) are what a host may pass; a factory without them declares the keyword
arguments of its signature that have defaults. No ROS import.
"""

import hashlib
import importlib
import importlib.util
import inspect
import re
import sys
from collections.abc import Callable, Mapping
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from types import ModuleType
from typing import Any

from cndsc_core.builders import BUILTIN_CONTROLLERS, known_gains
from cndsc_core.checks import ParameterError
from cndsc_core.controllers import ControllerError, Parameter, SampledController
from cndsc_core.dsc import MAX_DT_OVER_ALPHA
from cndsc_core.timebase import period_ns, seconds

__all__ = ['ENTRY_POINT_GROUP', 'ControllerSpec', 'controller_names', 'declared_parameters',
           'resolve', 'create', 'host']

#: The entry-point group in which installed packages register controllers.
ENTRY_POINT_GROUP = 'cndsc.controllers'
_NAME = re.compile(r'^[A-Za-z][A-Za-z0-9_]*$')


class ControllerSpec:
    """A resolved spec: its node-friendly ``name``, the ``factory``, its ``parameters``.

    Attributes
    ----------
    spec : str
        As given.
    name : str
        A valid ROS node name: the registered name, else the class's ``name`` attribute,
        else the class name in snake case.
    factory : callable
        ``factory(order=n, **values)`` -> controller.
    parameters : tuple of Parameter
        What the factory takes besides ``order``.
    """

    def __init__(self, spec: str, name: str, factory: Callable[..., Any]) -> None:
        self.spec, self.factory = spec, factory
        self.parameters = declared_parameters(spec, factory)
        self.name = name
        if not _NAME.match(self.name):
            raise ControllerError(f'{spec}: {self.name!r} is not a valid node name (letters, '
                                  'digits and _, a letter first)')

    def defaults(self) -> dict[str, Any]:
        """``{name: default}`` of every declared parameter."""
        return {p.name: p.default for p in self.parameters}


def _as_parameter(spec: str, entry: object) -> Parameter:
    if isinstance(entry, Parameter):
        return entry
    if isinstance(entry, Mapping):
        return Parameter(**entry)
    if isinstance(entry, (tuple, list)) and 2 <= len(entry) <= 4:
        bounds = entry[3] if len(entry) == 4 else {}
        return Parameter(entry[0], entry[1], entry[2] if len(entry) > 2 else '', **bounds)
    raise ControllerError(f'{spec}: PARAMETERS entries must be Parameter, a mapping or '
                          f'(name, default[, description[, bounds]]) (got {entry!r})')


def _plain(value: Any) -> Any:
    """A default as a ROS parameter can hold it: tuples become lists."""
    return list(value) if isinstance(value, tuple) else value


def declared_parameters(spec: str, factory: Callable[..., Any]) -> tuple[Parameter, ...]:
    """The factory's ``PARAMETERS``; without them, the keyword arguments (with defaults) of
    its signature after ``order``."""
    explicit = getattr(factory, 'PARAMETERS', None)
    if explicit is not None:
        try:
            return tuple(_as_parameter(spec, entry) for entry in explicit)
        except TypeError as error:
            raise ControllerError(f'{spec}: bad PARAMETERS entry: {error}') from None
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):
        return ()
    return tuple(Parameter(name, _plain(p.default), '')
                 for name, p in signature.parameters.items()
                 if name != 'order' and p.default is not inspect.Parameter.empty
                 and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY))


def _installed() -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def controller_names() -> list[str]:
    """Every registered name: the built-in kinds, then installed plugins."""
    return list(BUILTIN_CONTROLLERS) + sorted(set(_installed()) - set(BUILTIN_CONTROLLERS))


def _snake(name: str) -> str:
    return re.sub(r'(?<!^)(?=[A-Z])', '_', name).lower()


def _named(spec: str, factory: Callable[..., Any]) -> str:
    return getattr(factory, 'name', None) or _snake(getattr(factory, '__name__', 'controller'))


#: Modules of PATH.py specs already run, by (resolved path, content digest): a spec resolved
#: again (a comparison resolves each several times) reuses its module unless the file changed.
_FILE_MODULES: dict[tuple[str, str], ModuleType] = {}


def _load_file(spec: str, path: str, attribute: str) -> Callable[..., Any]:
    file = Path(path)
    if not file.is_file():
        raise ControllerError(f'{spec}: no such file {file}')
    key = (str(file.resolve()), hashlib.sha256(file.read_bytes()).hexdigest())
    module = _FILE_MODULES.get(key)
    if module is None:
        module_name = f'cndsc_controller_file_{abs(hash(key))}'
        loader_spec = importlib.util.spec_from_file_location(module_name, file)
        # A path ending in .py always gets a spec with a source loader.
        assert loader_spec is not None and loader_spec.loader is not None
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[module_name] = module
        try:
            loader_spec.loader.exec_module(module)
        except Exception as error:  # the user's code: any error means it cannot be loaded
            del sys.modules[module_name]
            raise ControllerError(f'{spec}: {file} does not load: {type(error).__name__}: '
                                  f'{error}') from None
        _FILE_MODULES[key] = module
    return _attribute(spec, module, attribute)


def _load_module(spec: str, module_name: str, attribute: str) -> Callable[..., Any]:
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ControllerError(f'{spec}: cannot import {module_name}: {error}') from None
    return _attribute(spec, module, attribute)


def _attribute(spec: str, module: ModuleType, attribute: str) -> Callable[..., Any]:
    factory = getattr(module, attribute, None)
    if factory is None:
        raise ControllerError(f'{spec}: no {attribute} in {module.__name__}')
    if not callable(factory):
        raise ControllerError(f'{spec}: {attribute} is not a class or function')
    if isinstance(factory, type) and not callable(getattr(factory, 'step', None)):
        raise ControllerError(f'{spec}: {attribute} has no method step(t, x, y_r, dy_r, dt)')
    return factory


def resolve(spec: object) -> ControllerSpec:
    """The :class:`ControllerSpec` of ``spec``; ControllerError (one line) if it cannot be."""
    if not isinstance(spec, str) or not spec:
        raise ControllerError(f'controller spec must be a non-empty string (got {spec!r})')
    if spec in BUILTIN_CONTROLLERS:
        return ControllerSpec(spec, spec, BUILTIN_CONTROLLERS[spec])
    if ':' not in spec:
        installed = _installed()
        if spec not in installed:
            raise ControllerError(
                f'{spec}: not a registered controller (known: {", ".join(controller_names())}'
                '), nor PATH.py:CLASS or module:CLASS')
        try:
            factory = installed[spec].load()
        except Exception as error:  # a broken plugin package
            raise ControllerError(f'{spec}: its entry point does not load: '
                                  f'{type(error).__name__}: {error}') from None
        return ControllerSpec(spec, spec, factory)
    location, _, attribute = spec.rpartition(':')
    if not location or not attribute.isidentifier():
        raise ControllerError(f'{spec}: expected PATH.py:CLASS or module:CLASS')
    if location.endswith('.py'):
        factory = _load_file(spec, location, attribute)
    else:
        factory = _load_module(spec, location, attribute)
    return ControllerSpec(spec, _named(spec, factory), factory)


def create(spec: str | ControllerSpec, order: int, **values: Any) -> SampledController:
    """A fresh :class:`SampledController` of ``spec`` for a plant of order n.

    Parameters
    ----------
    spec : str or ControllerSpec
    order : int
        n, the plant order.
    **values
        Values of the spec's declared parameters (undeclared names are errors).

    Raises
    ------
    ControllerError, ParameterError
        A spec that does not resolve, an unknown parameter, or a factory that refuses.
    """
    resolved = spec if isinstance(spec, ControllerSpec) else resolve(spec)
    declared = resolved.defaults()
    unknown = sorted(set(values) - set(declared))
    if unknown:
        raise ParameterError(f'{unknown[0]}: unknown parameter of controller {resolved.name}'
                             f'; known: {", ".join(declared) or "none"}')
    try:
        law = resolved.factory(order=order, **{**declared, **values})
    except (ParameterError, ControllerError):
        raise
    except Exception as error:  # the user's constructor
        raise ControllerError(f'{resolved.spec}: construction failed: '
                              f'{type(error).__name__}: {error}') from None
    return SampledController(law, resolved.name)


def host(spec: Any, order: int, values: Mapping[str, Any],
         rate: float) -> tuple[SampledController, int]:
    """The controller a host (the controller node, the in-process loop) runs: ``spec``
    built with its checked parameter ``values`` for the plant order, at ``rate`` [Hz].

    The order is ``order``, or (0) that of the known gains of a law that has ``example``
    and ``g``; the sample period dt = 1/rate must be within the controller's ``max_dt``.

    Returns
    -------
    (SampledController, int)
        The controller and the plant order n.

    Raises
    ------
    ParameterError
        Naming the parameter (``controller``, ``order``, ``rate`` or one of ``values``).
    """
    if 'example' in values and 'g' in values:  # a law that knows the plant's g_i
        order = known_gains(order or None, values['example'], values['g']).order
    if order < 1:
        raise ParameterError(f'order: {spec.name} needs the plant order n (got 0)')
    try:
        controller = create(spec, order, **values)
    except ControllerError as error:
        raise ParameterError(f'controller: {error}') from None
    dt = seconds(period_ns(rate))
    if dt > controller.max_dt:
        why = (f'the command filters need dt <= {MAX_DT_OVER_ALPHA} × min(alpha) = '
               if 'alpha' in values else f'{spec.name} accepts dt <= ')
        raise ParameterError(
            f'rate: {rate} Hz gives dt = {dt} s, but {why}{controller.max_dt} s, '
            f'i.e. rate >= {1.0 / controller.max_dt:g} Hz'
            + (' (or larger alpha)' if 'alpha' in values else ''))
    return controller, order
