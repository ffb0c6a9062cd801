"""Build plant, reference and controller from flat parameters, as nodes and scripts give them.

One place turns the parameter names of the ROS nodes (and of the in-process tools) into
core objects, so that the node graph and the in-process loop build identical objects.
"""

import numpy as np

from cndsc_core.checks import ParameterError
from cndsc_core.dsc import CONTROLLER_KINDS, DscGains
from cndsc_core.plants import EXAMPLES, StrictFeedbackPlant
from cndsc_core.rbf import PAPER_GRID, grid_bank
from cndsc_core.reference import make_reference

__all__ = ['DEFAULT_CONTROLLER_PARAMETERS', 'flatten_counts', 'split_counts', 'build_plant',
           'build_controller', 'build_reference']


def flatten_counts(counts):
    """((21,), (7, 7), (7, 7, 3)) -> [21, 7, 7, 7, 7, 3] (network 1 first)."""
    return [int(c) for network in counts for c in network]


#: The paper's controller parameters (Section VI), by node parameter name.
DEFAULT_CONTROLLER_PARAMETERS = {
    'k': [20.0] * 3, 'gamma': [10.0] * 3, 'delta': [0.001] * 3, 'alpha': [0.005] * 2,
    'beta': [5.0] * 3, 'gamma_z': [1.0] * 3,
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


def build_plant(example=0, f=(), g=()):
    """The paper's example 1-3, or (example = 0) the plant of expression lists f and g."""
    if example:
        if example not in EXAMPLES:
            raise ParameterError(f'example: must be 1, 2, 3, or 0 for f/g given (got {example})')
        f, g = EXAMPLES[example]['f'], EXAMPLES[example]['g']
        return StrictFeedbackPlant(f, g, name=f'example{example}')
    return StrictFeedbackPlant(f, g, name='plant')


def build_controller(kind, plant, **parameters):
    """A fresh controller of ``kind`` knowing the gains g_i of ``plant``, from node parameters.

    Parameters
    ----------
    kind : str
        'dsc_pe' or 'dsc_classic'.
    plant : KnownGains or StrictFeedbackPlant
        Supplies the order n and the known gains g_i (Remark 9); f_i is never used.
    **parameters
        Any of :data:`DEFAULT_CONTROLLER_PARAMETERS` (the rest take the paper's values).
    """
    if kind not in CONTROLLER_KINDS:
        raise ParameterError(
            f'controller: must be one of {", ".join(CONTROLLER_KINDS)} (got {kind!r})')
    unknown = set(parameters) - set(DEFAULT_CONTROLLER_PARAMETERS)
    if unknown:
        raise ParameterError(f'{sorted(unknown)[0]}: unknown controller parameter; known: '
                             f'{", ".join(DEFAULT_CONTROLLER_PARAMETERS)}')
    p = {**DEFAULT_CONTROLLER_PARAMETERS, **parameters}
    n = plant.order
    gains = DscGains(order=n, k=p['k'], gamma=p['gamma'], delta=p['delta'], alpha=p['alpha'],
                     beta=p['beta'], gamma_z=p['gamma_z'])
    for name in ('grid_lower', 'grid_upper'):
        if len(p[name]) != n:
            raise ParameterError(f'{name}: needs {n} values, one per state (got {p[name]})')
    for i, (low, high) in enumerate(zip(p['grid_lower'], p['grid_upper'])):
        if not high > low:
            raise ParameterError(f'grid_upper[{i}]: must be > grid_lower[{i}] = {low} '
                                 f'(got {high})')
    bank = grid_bank(np.asarray(p['grid_lower'], float), np.asarray(p['grid_upper'], float),
                     split_counts(p['grid_counts'], n), p['sigma_scale'])
    return CONTROLLER_KINDS[kind](plant.g_list, bank, gains)


def build_reference(kind='sine', **parameters):
    """A reference signal (see :func:`cndsc_core.reference.make_reference`)."""
    return make_reference(kind, **parameters)
