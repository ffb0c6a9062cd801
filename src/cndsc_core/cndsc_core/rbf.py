"""Gaussian RBF networks (3)-(6) on full grids of centers.

    f̂_i = ŵ_iᵀ θ_i(x̄_i),   θ_ij(X) = exp(-|X - ξ_j|² / (2σ_i²)) / (√(2π) σ_i)^M   (4)

M = dim(X) = i. Centers ξ_j lie on the product of evenly spaced axes. The paper gives no
width; our convention (``docs/design/equations.md``): σ_i = ``sigma_scale`` × the
smallest spacing between neighbouring centers along any axis of network i.

:class:`RbfNetwork` is one network; :class:`RbfBank` stacks the n networks of a DSC
controller (network i on x̄_i) so that all activations are one vectorised evaluation.
"""

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from cndsc_core.checks import ParameterError, finite_vector, positive_scalar

__all__ = ['CenterBoxWatch', 'center_box_line', 'PAPER_GRID', 'RbfNetwork', 'RbfBank', 'grid_bank']


class RbfNetwork:
    """One Gaussian RBF network with centers on a full grid.

    Parameters
    ----------
    lower, upper : sequence of float, length M
        Grid bounds per input axis (lower < upper where the axis has more than one center).
    counts : sequence of int, length M
        Centers per axis (>= 1, at least one axis >= 2).
    sigma_scale : float, optional
        σ = sigma_scale × smallest center spacing (default 1, the project's convention).
    name : str, optional
        Label used in error messages.
    """

    def __init__(self, lower: ArrayLike, upper: ArrayLike, counts: Iterable[int],
                 sigma_scale: float = 1.0, name: str = 'network') -> None:
        low = finite_vector(f'{name}.lower', lower)
        high = finite_vector(f'{name}.upper', upper, low.size)
        sizes = list(counts)
        if len(sizes) != low.size:
            raise ParameterError(
                f'{name}.counts: needs {low.size} counts, one per axis (got {sizes!r})')
        for a, count in enumerate(sizes):
            if isinstance(count, bool) or not float(count).is_integer() or count < 1:
                raise ParameterError(
                    f'{name}.counts[{a}]: must be an integer >= 1 (got {count!r})')
        sizes = [int(c) for c in sizes]
        if max(sizes) < 2:
            raise ParameterError(
                f'{name}.counts: at least one axis needs >= 2 centers to define σ '
                f'(got {sizes})')
        spacings = []
        for a, count in enumerate(sizes):
            if count >= 2:
                if not high[a] > low[a]:
                    raise ParameterError(
                        f'{name}.upper[{a}]: must be > lower[{a}] = {low[a]} '
                        f'(got {high[a]})')
                spacings.append((high[a] - low[a]) / (count - 1))
        self.sigma_scale = positive_scalar(f'{name}.sigma_scale', sigma_scale)
        self.dim = low.size
        self.counts = tuple(sizes)
        self.sigma = self.sigma_scale * min(spacings)
        axes = [np.linspace(lo, hi, c) if c >= 2 else np.array([(lo + hi) / 2.0])
                for lo, hi, c in zip(low, high, sizes)]
        grid = np.meshgrid(*axes, indexing='ij')
        #: Centers ξ_j, shape (N, M); the last axis varies fastest.
        self.centers = np.stack([axis.ravel() for axis in grid], axis=1)
        #: (√(2π) σ)^-M, the normalisation of (4).
        self.normalisation = (math.sqrt(2.0 * math.pi) * self.sigma) ** (-self.dim)

    @property
    def size(self) -> int:
        """Number of nodes N."""
        return self.centers.shape[0]

    def activations(self, x: ArrayLike) -> np.ndarray:
        """θ(X) of (4) for one input ``x`` (M,), all N nodes at once; returns shape (N,)."""
        diff = self.centers - np.asarray(x, dtype=float)
        return self.normalisation * np.exp(
            -np.einsum('ij,ij->i', diff, diff) / (2.0 * self.sigma ** 2))


class RbfBank:
    """The n networks of a DSC controller, network i on x̄_i = (x1..xi), stacked.

    Parameters
    ----------
    networks : sequence of RbfNetwork
        Network i (0-based) must have input dimension i + 1.
    """

    def __init__(self, networks: Iterable[RbfNetwork]) -> None:
        networks = list(networks)
        order = len(networks)
        for i, network in enumerate(networks):
            if network.dim != i + 1:
                raise ParameterError(
                    f'network{i + 1}: must take x1..x{i + 1} ({i + 1} inputs), '
                    f'it takes {network.dim}')
        self.networks = tuple(networks)
        self.order = order
        self.sizes = tuple(network.size for network in networks)
        self.starts = np.concatenate([[0], np.cumsum(self.sizes)[:-1]]).astype(np.intp)
        #: Network index of every node, shape (N_total,).
        self.node_network = np.repeat(np.arange(order), self.sizes)
        centers = np.zeros((self.total_size, order))
        mask = np.zeros((self.total_size, order))
        for i, network in enumerate(networks):
            rows = slice(self.starts[i], self.starts[i] + network.size)
            centers[rows, :i + 1] = network.centers
            mask[rows, :i + 1] = 1.0
        sigmas = np.array([network.sigma for network in networks])
        neg = (-0.5 / sigmas ** 2)[self.node_network]
        normalisation = np.array([n.normalisation for n in networks])[self.node_network]
        # (4) in one matrix-vector product: with X_i = x̄_i zero-padded to n,
        #   log θ_ij = log norm_i - (|ξ_j|² - 2 ξ_j·X + |X|²) / (2σ_i²)
        #            = offset_j + [ξ_j/σ_i², -1/(2σ_i²)·mask_j] · [x, x²]
        self._offset = np.log(normalisation) + neg * np.einsum('ij,ij->i', centers, centers)
        self._linear = np.hstack([-2.0 * neg[:, None] * centers, neg[:, None] * mask])

    @property
    def total_size(self) -> int:
        """Total number of nodes over all networks."""
        return int(sum(self.sizes))

    def activations(self, x: np.ndarray) -> np.ndarray:
        """θ_i(x̄_i) of (4) for i = 1..n, concatenated; ``x`` shape (n,), returns (N_total,)."""
        return np.exp(self._offset + self._linear @ np.concatenate([x, x * x]))

    @property
    def center_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper), shape (n,) each: the box of state space the centers cover, per
        state x_j over every network that takes it."""
        last = self.networks[-1].centers  # network n takes x1..xn
        return last.min(axis=0), last.max(axis=0)

    def per_network_sum(self, values: np.ndarray) -> np.ndarray:
        """Sum ``values`` (N_total,) over the nodes of each network; returns (n,)."""
        return np.add.reduceat(values, self.starts)

    def split(self, values: np.ndarray) -> list[np.ndarray]:
        """Split a stacked (N_total,) array into the n per-network arrays."""
        return np.split(values, self.starts[1:])


#: Section VI's grid: centers evenly spaced over [-1,1] × [-3,3] × [-5,5]; network 1 has
#: 21 nodes on x1, network 2 has 7 × 7 = 49 on (x1, x2), network 3 7 × 7 × 3 = 147.
PAPER_GRID: dict[str, Any] = {'lower': (-1.0, -3.0, -5.0), 'upper': (1.0, 3.0, 5.0),
              'counts': ((21,), (7, 7), (7, 7, 3))}


def grid_bank(lower: Sequence[float], upper: Sequence[float], counts: Sequence[Sequence[int]],
              sigma_scale: float = 1.0) -> RbfBank:
    """Build the n networks of a controller on one state-space box.

    Parameters
    ----------
    lower, upper : sequence of float, length n
        Box over which the centers are spread, per state axis x1..xn.
    counts : sequence of sequence of int, length n
        counts[i] = centers per axis of network i + 1 (i + 1 integers).
    sigma_scale : float
        Scale on the σ convention (see module doc).
    """
    order = len(lower)
    if len(counts) != order:
        raise ParameterError(
            f'grid_counts: needs one grid per network, {order} networks (got {len(counts)})')
    return RbfBank(
        RbfNetwork(lower[:i + 1], upper[:i + 1], counts[i], sigma_scale, name=f'network{i + 1}')
        for i in range(order))


class CenterBoxWatch:
    """How far the states leave the networks' center box during a run: outside it the
    Gaussian activations (4) vanish and f̂_i cannot follow (the estimate stays near 0).

    Parameters
    ----------
    lower, upper : array_like (n,)
        The box (:attr:`RbfBank.center_box`).
    """

    def __init__(self, lower: ArrayLike, upper: ArrayLike) -> None:
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self.steps = 0
        self.outside = np.zeros(self.lower.size, dtype=np.int64)
        self.excursion = np.zeros(self.lower.size)  # largest distance beyond the box
        self.extreme = np.full(self.lower.size, np.nan)  # the state value there
        self._bounds = list(zip(self.lower.tolist(), self.upper.tolist()))

    def update(self, x: Sequence[float] | np.ndarray) -> None:
        """Count one step at state ``x`` (n,)."""
        self.steps += 1
        if all(low <= v <= high for (low, high), v in zip(self._bounds, x)):
            return  # inside the box (the usual case, checked on floats): nothing changes
        state = np.asarray(x, dtype=float)
        beyond = np.maximum(self.lower - state, state - self.upper)
        self.outside += beyond > 0
        farther = beyond > self.excursion
        self.excursion[farther] = beyond[farther]
        self.extreme[farther] = state[farther]

    def report(self) -> dict[str, dict[str, Any]]:
        """Per state that left the box (name 'x{j}'): the fraction of steps outside, the
        largest excursion beyond it, the state value there and the box; {} if none left."""
        return {f'x{j + 1}': {'fraction_outside': float(self.outside[j] / self.steps),
                              'largest_excursion': float(self.excursion[j]),
                              'value': float(self.extreme[j]),
                              'box': [float(self.lower[j]), float(self.upper[j])]}
                for j in np.flatnonzero(self.outside)}


def center_box_line(report: dict[str, dict[str, Any]]) -> str:
    """One line of a :meth:`CenterBoxWatch.report`: 'x3 outside 42.0 % of the steps, ...'."""
    return '; '.join(f'{name} outside {100 * r["fraction_outside"]:.1f} % of the steps, '
                     f'at most {r["largest_excursion"]:.3g} beyond (reached {r["value"]:.4g}, '
                     f'box [{r["box"][0]:g}, {r["box"][1]:g}])' for name, r in report.items())
