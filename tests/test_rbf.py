"""RBF networks (3)-(6): grid sizes, the σ convention and θ against hand computation."""

import math
import re

import numpy as np
import pytest
from numpy.testing import assert_allclose

from cndsc_core.checks import ParameterError
from cndsc_core.rbf import PAPER_GRID, CenterBoxWatch, RbfNetwork, grid_bank


def paper_bank():
    return grid_bank(PAPER_GRID['lower'], PAPER_GRID['upper'], PAPER_GRID['counts'])


def test_paper_network_sizes_and_sigma():
    # Section VI: 21, 7 x 7 = 49 and 7 x 7 x 3 = 147 nodes. σ_i = smallest center spacing:
    # network 1: 2/20 = 0.1; network 2: min(2/6, 6/6) = 1/3; network 3: min(1/3, 1, 10/2).
    bank = paper_bank()
    assert bank.sizes == (21, 49, 147)
    assert bank.total_size == 217
    assert_allclose([net.sigma for net in bank.networks], [0.1, 1 / 3, 1 / 3], rtol=1e-15)


def test_grid_centers_span_the_box():
    network = RbfNetwork([-1, -3, -5], [1, 3, 5], [7, 7, 3])
    assert network.centers.shape == (147, 3)
    assert_allclose(network.centers.min(axis=0), [-1, -3, -5])
    assert_allclose(network.centers.max(axis=0), [1, 3, 5])
    assert_allclose(np.unique(network.centers[:, 2]), [-5, 0, 5])
    assert len({tuple(c) for c in network.centers}) == 147


def test_theta_against_hand_computation():
    # Node 0 of the 7 x 7 network sits at ξ = (-1, -3); σ = 1/3, M = 2.
    network = RbfNetwork([-1, -3], [1, 3], [7, 7])
    x = np.array([0.2, 0.5])
    sigma = 1 / 3
    by_hand = math.exp(-((0.2 + 1) ** 2 + (0.5 + 3) ** 2) / (2 * sigma ** 2)) \
        / (math.sqrt(2 * math.pi) * sigma) ** 2
    assert_allclose(network.activations(x)[0], by_hand, rtol=1e-13)
    # The node at the grid point nearest x, (1/3, 0), by hand as well.
    j = int(np.argmin(np.sum((network.centers - [1 / 3, 0.0]) ** 2, axis=1)))
    assert_allclose(network.centers[j], [1 / 3, 0.0], atol=1e-15)
    nearest = math.exp(-((0.2 - 1 / 3) ** 2 + 0.5 ** 2) / (2 * sigma ** 2)) \
        / (2 * math.pi * sigma ** 2)
    assert_allclose(network.activations(x)[j], nearest, rtol=1e-13)


def test_theta_one_dimensional_peak_is_the_gaussian_density():
    network = RbfNetwork([-1], [1], [21])
    theta = network.activations([0.0])
    assert_allclose(theta.max(), 1 / (math.sqrt(2 * math.pi) * 0.1), rtol=1e-13)
    assert int(np.argmax(theta)) == 10


def test_bank_equals_networks_evaluated_one_by_one():
    bank = paper_bank()
    x = np.array([0.3, -1.2, 2.5])
    stacked = bank.activations(x)
    # The bank expands |x - ξ|² into one matrix product: equal up to rounding, which is
    # relative to the exponent (values far from every center carry ~1e-13 relative error).
    for i, (network, part) in enumerate(zip(bank.networks, bank.split(stacked))):
        assert_allclose(part, network.activations(x[:i + 1]), rtol=1e-11)
    w = np.random.default_rng(1).normal(size=bank.total_size)
    assert_allclose(bank.per_network_sum(w * stacked),
                    [wi @ ti for wi, ti in zip(bank.split(w), bank.split(stacked))], rtol=1e-12)


def test_sigma_scale_multiplies_the_convention():
    assert RbfNetwork([-1], [1], [21], sigma_scale=2.5).sigma == pytest.approx(0.25)


@pytest.mark.parametrize('kwargs, message', [
    ({'counts': [0, 7]}, 'counts[0]: must be an integer >= 1 (got 0)'),
    ({'counts': [7.5, 7]}, 'counts[0]: must be an integer >= 1 (got 7.5)'),
    ({'counts': [1, 1]}, 'at least one axis needs >= 2 centers'),
    ({'counts': [7]}, 'counts: needs 2 counts'),
    ({'upper': [-2, 3]}, 'upper[0]: must be > lower[0]'),
    ({'lower': [float('nan'), -3]}, 'lower[0]: must be finite (got nan)'),
    ({'sigma_scale': 0.0}, 'sigma_scale: must be > 0 (got 0.0)'),
    ({'sigma_scale': float('inf')}, 'sigma_scale: must be finite (got inf)'),
])
def test_bad_network_definitions_are_rejected(kwargs, message):
    args = {'lower': [-1, -3], 'upper': [1, 3], 'counts': [7, 7], **kwargs}
    with pytest.raises(ParameterError, match=re.escape(message)):
        RbfNetwork(**args, name='network2')


def test_grid_counts_per_network_checked():
    with pytest.raises(ParameterError, match='grid_counts: needs one grid per network'):
        grid_bank([-1, -3, -5], [1, 3, 5], [[21], [7, 7]])


def test_center_box_watch_counts_steps_outside_and_the_farthest_excursion():
    watch = CenterBoxWatch([-1.0, -3.0], [1.0, 3.0])
    for x in ([0.0, 0.0], [1.5, 0.0], [0.0, -3.5], [1.2, 2.0], [0.0, float('nan')],
              [float('nan'), -3.2]):
        watch.update(x)
    report = watch.report()
    assert set(report) == {'x1', 'x2'}
    assert report['x1']['fraction_outside'] == 2 / 6
    assert report['x1']['largest_excursion'] == 0.5 and report['x1']['value'] == 1.5
    assert report['x2'] == {'fraction_outside': 2 / 6, 'largest_excursion': 0.5,
                            'value': -3.5, 'box': [-3.0, 3.0]}
    inside = CenterBoxWatch([-1.0], [1.0])
    inside.update([1.0])  # on the edge is inside
    assert inside.report() == {}
