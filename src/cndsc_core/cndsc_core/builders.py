"""Build plant, reference and controller from flat parameters, as nodes and scripts give them.

One place turns the parameter names of the ROS nodes (and of the in-process tools) into
core objects, so that the node graph and the in-process loop build identical objects.
"""

import math

import numpy as np

from cndsc_core.checks import Declared, ParameterError
from cndsc_core.controllers import Parameter
from cndsc_core.dsc import CONTROLLER_KINDS, DscGains
from cndsc_core.plants import EXAMPLES, KnownGains, StrictFeedbackPlant
from cndsc_core.rbf import PAPER_GRID, grid_bank
from cndsc_core.reference import REFERENCE_KINDS, make_reference

__all__ = ['DEFAULT_CONTROLLER_PARAMETERS', 'BUILTIN_CONTROLLERS', 'PLANT_PARAMETERS',
           'REFERENCE_PARAMETERS', 'KIND_PARAMETERS', 'flatten_counts', 'split_counts',
           'build_plant', 'build_controller', 'build_reference']


def flatten_counts(counts):
    """((21,), (7, 7), (7, 7, 3)) -> [21, 7, 7, 7, 7, 3] (network 1 first)."""
    return [int(c) for network in counts for c in network]


#: The paper's controller parameters (Section VI), by node parameter name; a one-value list
#: stands for every index.
DEFAULT_CONTROLLER_PARAMETERS = {
    'k': [20.0], 'gamma': [10.0], 'delta': [0.001], 'alpha': [0.005], 'beta': [5.0],
    'gamma_z': [1.0],
    'grid_lower': list(PAPER_GRID['lower']), 'grid_upper': list(PAPER_GRID['upper']),
    'grid_counts': flatten_counts(PAPER_GRID['counts']),
    'sigma_scale': 1.0,
}


def split_counts(flat, order):
    """Inverse of :func:`flatten_counts`: network i takes the next i counts."""
    flat = list(flat)
    needed = order * (order + 1) // 2
    if len(flat) != needed:
        raise ParameterError(
            f'grid_counts: needs {needed} integers for n = {order} (network i gives i counts '
            f'per axis, network 1 first) (got {len(flat)}: {flat})')
    counts, start = [], 0
    for i in range(1, order + 1):
        counts.append(flat[start:start + i])
        start += i
    return counts


#: The plant node's parameters that define the plant and its integration (plant_node.py
#: declares them from here; the in-process stand-in checks them).
PLANT_PARAMETERS = {
    'example': Declared(1, 'paper example 1-3 (Section VI); 0 = use f, g', 0, 3),
    'f': Declared([''], 'f_1..f_n as expressions in x1..xi (example 0 only)'),
    'g': Declared([''], 'g_1..g_n as expressions in x1..xi (example 0 only)'),
    'x0': Declared([0.0], 'initial state x(0), one value per state (a single value is used '
                   'for every state)'),
    'substeps': Declared(1, 'RK4 sub-steps per sample', 1, 1000),
    'g_factor': Declared([1.0], 'model mismatch: factor on the true g_i, one value or one per '
                         'state (the controller keeps its nominal g_i)'),
}
#: The reference node's parameters that define the signal (reference_node.py declares them
#: from here): the kind, and every kind's own (:data:`KIND_PARAMETERS`).
REFERENCE_PARAMETERS = {
    'kind': Declared('sine', 'reference signal', choices=tuple(REFERENCE_KINDS)),
    'amplitude': Declared(1.0, 'amplitude A / step height'),
    'frequency': Declared(1.0, 'angular frequency ω [rad/s] (sine)', above=0, high=1e9),
    'phase': Declared(0.0, 'phase [rad] (sine)'),
    'offset': Declared(0.0, 'constant offset'),
    'amplitudes': Declared([1.0, 0.5], 'A_j (sum_of_sines)'),
    'frequencies': Declared([1.0, 2.0], 'ω_j [rad/s] (sum_of_sines)', above=0, high=1e9),
    'phases': Declared([0.0, 0.0], 'φ_j [rad] (sum_of_sines)'),
    'step_time': Declared(1.0, 'step time t0 [s] (filtered_step)', 0.0, 1e9),
    'bandwidth': Declared(2.0, 'filter corner ω [rad/s] (filtered_step)', above=0, high=1e9),
}
#: The parameters of each reference kind (the reference refuses the others).
KIND_PARAMETERS = {
    'sine': ('amplitude', 'frequency', 'phase', 'offset'),
    'sum_of_sines': ('amplitudes', 'frequencies', 'phases', 'offset'),
    'filtered_step': ('amplitude', 'step_time', 'bandwidth', 'offset'),
}


def build_plant(example=0, f=(), g=(), g_factor=(1.0,)):
    """The paper's example 1-3, or (example = 0) the plant of expression lists f and g.

    ``g_factor`` (one value, or one per state) scales the plant's true g_i: a model
    mismatch, since the controller keeps the nominal g_i it is given. Factors of 1 leave the
    plant as defined.
    """
    if example:
        if example not in EXAMPLES:
            raise ParameterError(f'example: must be 1, 2, 3, or 0 for f/g given (got {example})')
        f, g = EXAMPLES[example]['f'], EXAMPLES[example]['g']
    name = f'example{example}' if example else 'plant'
    factors = list(g_factor)
    if len(factors) not in (1, len(g)):
        raise ParameterError(f'g_factor: needs one value or one per state, n = {len(g)} '
                             f'(got {len(factors)})')
    factors = factors * len(g) if len(factors) == 1 else factors
    for i, c in enumerate(factors):
        if not (math.isfinite(c) and c != 0):
            raise ParameterError(f'g_factor[{i}]: must be finite and nonzero (got {c})')
    if any(c != 1.0 for c in factors):
        if not all(isinstance(gi, str) for gi in g):
            raise ParameterError('g_factor: applies to g given as expressions only')
        g = [gi if c == 1.0 else f'{c!r} * ({gi})' for c, gi in zip(factors, g)]
    return StrictFeedbackPlant(f, g, name=name)


#: Parameters DSC-CLASSIC does not have.
COMPOSITE_ONLY = ('beta', 'gamma_z')


def _parameters(kind):
    """The declared parameters of a DSC kind: the known gains, then the law's."""
    positive = {'above': 0.0, 'high': 1e12}
    law = {
        'k': ('tracking gains k_i > 0, one per state (one value: every state)', positive),
        'gamma': ('adaptation rates γ_i > 0, one per state', positive),
        'delta': ('δ-modification constants δ_i > 0, one per state', positive),
        'alpha': ('command-filter time constants α_2..α_n [s] > 0', positive),
        'beta': ('estimator gains β_i > 0', positive),
        'gamma_z': ('prediction-error weights γ_zi > 0', positive),
        'grid_lower': ('lower corner of the RBF center box, per state', {}),
        'grid_upper': ('upper corner of the RBF center box, per state', {}),
        'grid_counts': ('centers per axis, network 1 first (network i gives i counts)',
                        {'low': 1, 'high': 100000}),
        'sigma_scale': ('σ_i = sigma_scale × smallest center spacing of network i', positive),
    }
    known = [Parameter('example', 1, 'paper example 1-3 whose known g_i to use; 0 = use g',
                       low=0, high=3),
             Parameter('g', [''], 'known gains g_1..g_n as expressions (example 0 only)')]
    return tuple(known + [Parameter(name, DEFAULT_CONTROLLER_PARAMETERS[name], text, **bounds)
                          for name, (text, bounds) in law.items()
                          if kind == 'dsc_pe' or name not in COMPOSITE_ONLY])


def _broadcast(value):
    """A one-value list stands for every index (as a scalar does for DscGains)."""
    return value[0] if isinstance(value, (list, tuple)) and len(value) == 1 else value


def _dsc(kind, gains_source, parameters):
    unknown = set(parameters) - set(DEFAULT_CONTROLLER_PARAMETERS)
    if kind != 'dsc_pe':
        unknown |= set(parameters) & set(COMPOSITE_ONLY)
    if unknown:
        known = [p.name for p in _parameters(kind) if p.name not in ('example', 'g')]
        raise ParameterError(f'{sorted(unknown)[0]}: unknown parameter of {kind}; known: '
                             f'{", ".join(known)}')
    p = {**DEFAULT_CONTROLLER_PARAMETERS, **parameters}
    n = gains_source.order
    composite = {name: _broadcast(p[name]) for name in COMPOSITE_ONLY if kind == 'dsc_pe'}
    gains = DscGains(order=n, k=_broadcast(p['k']), gamma=_broadcast(p['gamma']),
                     delta=_broadcast(p['delta']), alpha=_broadcast(p['alpha']), **composite)
    for name in ('grid_lower', 'grid_upper'):
        if len(p[name]) != n:
            raise ParameterError(f'{name}: needs {n} values, one per state (got {p[name]})')
    for i, (low, high) in enumerate(zip(p['grid_lower'], p['grid_upper'])):
        if not high > low:
            raise ParameterError(f'grid_upper[{i}]: must be > grid_lower[{i}] = {low} '
                                 f'(got {high})')
    bank = grid_bank(np.asarray(p['grid_lower'], float), np.asarray(p['grid_upper'], float),
                     split_counts(p['grid_counts'], n), p['sigma_scale'])
    return CONTROLLER_KINDS[kind](gains_source.g_list, bank, gains)


def build_controller(kind, plant, **parameters):
    """A fresh controller of ``kind`` knowing the gains g_i of ``plant``, from node parameters.

    Parameters
    ----------
    kind : str
        'dsc_pe' or 'dsc_classic'.
    plant : KnownGains or StrictFeedbackPlant
        Supplies the order n and the known gains g_i (Remark 9); f_i is never used.
    **parameters
        The law's parameters of that kind (the rest take the paper's values); DSC-CLASSIC
        has no ``beta`` or ``gamma_z``.
    """
    if kind not in CONTROLLER_KINDS:
        raise ParameterError(
            f'controller: must be one of {", ".join(CONTROLLER_KINDS)} (got {kind!r})')
    return _dsc(kind, plant, parameters)


def known_gains(order, example, g):
    """The known gains of the paper's ``example`` (1-3), or (example 0) of the expressions g;
    ``order`` n, if given, must be theirs."""
    if example == 0 and list(g) in ([], ['']):
        raise ParameterError('g: example 0 needs the known gains g of the plant')
    if example != 0 and list(g) not in ([], ['']):
        raise ParameterError(f'g: the gains are given by example {example}; set example: 0')
    if example and example not in EXAMPLES:
        raise ParameterError(f'example: must be 1, 2, 3, or 0 for g given (got {example})')
    gains = KnownGains(EXAMPLES[example]['g'] if example else g,
                       name=f'example{example}' if example else 'plant')
    if order is not None and gains.order != order:
        raise ParameterError(f'example: its known gains are for n = {gains.order}, the plant '
                             f'has n = {order}')
    return gains


def _factory(kind):
    def factory(order, example=1, g=('',), **parameters):
        return _dsc(kind, known_gains(order, example, g), parameters)
    factory.name = kind
    factory.PARAMETERS = _parameters(kind)
    factory.__doc__ = f'{kind} for a plant of order n, from its declared parameters.'
    return factory


#: The built-in controller factories by kind: ``factory(order=n, **parameters)``.
BUILTIN_CONTROLLERS = {kind: _factory(kind) for kind in CONTROLLER_KINDS}


def build_reference(kind='sine', **parameters):
    """A reference signal (see :func:`cndsc_core.reference.make_reference`)."""
    return make_reference(kind, **parameters)
