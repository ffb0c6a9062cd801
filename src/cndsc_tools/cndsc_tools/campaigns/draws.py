"""Randomised node parameters of a campaign: distributions drawn from (seed, key).

A node parameter's value in ``base:`` (or one value of a ``grid:`` list) may be a
distribution instead of a number::

    plant.g_factor: {uniform: [0.9, 1.1]}                  # one value
    plant.x0: {uniform: [[-0.1, 0.1], [-0.1, 0.1], [0, 0]]}  # one value per state
    controller.sigma_scale: {normal: [1.0, 0.1]}           # mean, std

The value a point runs with is drawn from the point's seed and the key only, on a stream of
its own (numpy's PCG64 seeded with :data:`DRAW_STREAM`, the seed and a digest of the key),
apart from the disturbances' streams (:mod:`cndsc_core.disturbances`). So every controller
of a seed meets the same plant, another seed draws another one, and a resumed campaign
draws the same values again. Per state, the values are drawn in order from that stream.
No rclpy import.
"""

import hashlib
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ['DISTRIBUTIONS', 'DRAW_STREAM', 'DistributionError', 'is_distribution',
           'check_distribution', 'draw']

#: The distributions, with what their two numbers are.
DISTRIBUTIONS = {'uniform': 'low, high', 'normal': 'mean, std'}
#: The first word of every draw stream's seed ('draws' in ASCII): the draws never share a
#: stream with the disturbances (seeded by the run's seed alone).
DRAW_STREAM = 0x6472617773


class DistributionError(ValueError):
    """A distribution that cannot be drawn from (the message says why, in a line)."""


def is_distribution(value: object) -> bool:
    """Whether a spec value stands for a distribution (a mapping)."""
    return isinstance(value, dict)


def _pair(name: str, item: Any) -> tuple[float, float]:
    numbers = (isinstance(item, list) and len(item) == 2
               and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in item))
    if not numbers or not all(math.isfinite(v) for v in item):
        raise DistributionError(f'{name}: needs [{DISTRIBUTIONS[name]}], two finite numbers, '
                                f'or one such pair per state (got {item!r})')
    first, second = float(item[0]), float(item[1])
    if name == 'uniform' and not first < second:
        raise DistributionError(f'uniform: low must be < high (got {item!r})')
    if name == 'normal' and second < 0:
        raise DistributionError(f'normal: std must be >= 0 (got {item!r})')
    return first, second


def check_distribution(value: Mapping[str, Any]
                       ) -> tuple[str, list[tuple[float, float]], bool]:
    """``(name, pairs, per_state)`` of a distribution value; DistributionError otherwise."""
    if len(value) != 1:
        raise DistributionError(f'a distribution is one of {{uniform: [low, high]}} or '
                                f'{{normal: [mean, std]}} (got {value!r})')
    (name, arguments), = value.items()
    if name not in DISTRIBUTIONS:
        raise DistributionError(f'unknown distribution {name!r} (known: '
                                f'{", ".join(DISTRIBUTIONS)})')
    per_state = isinstance(arguments, list) and bool(arguments) and all(
        isinstance(item, list) for item in arguments)
    pairs = [_pair(name, item) for item in (arguments if per_state else [arguments])]
    return name, pairs, per_state


def _stream(seed: int, key: str) -> np.random.Generator:
    digest = int.from_bytes(hashlib.sha256(str(key).encode()).digest()[:8], 'little')
    return np.random.default_rng([DRAW_STREAM, int(seed), digest])


def draw(value: Mapping[str, Any], seed: int, key: str) -> float | list[float]:
    """The value of the distribution ``value`` for ``seed`` and the spec ``key``: a float,
    or a list of floats (one per state) for a per-state distribution."""
    name, pairs, per_state = check_distribution(value)
    rng = _stream(seed, key)
    if name == 'uniform':
        drawn = [float(rng.uniform(low, high)) for low, high in pairs]
    else:
        drawn = [float(rng.normal(mean, std)) for mean, std in pairs]
    return drawn if per_state else drawn[0]
