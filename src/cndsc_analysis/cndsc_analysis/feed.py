"""The lockstep inputs of a recorded run: its /plant/state and /reference, step by step.

What an open-loop re-evaluation feeds to a controller: for every recorded step t_k the
serialized /reference and /plant/state of that stamp, on one evenly spaced grid. ROS-free.
"""

from dataclasses import dataclass
from pathlib import Path

from cndsc_analysis.bag import BagError, PathLike, RunReader
from cndsc_core import topics
from cndsc_core.timebase import NS_PER_S, period_ns, seconds, stamp_ns_from_cdr

__all__ = ['Feed', 'load_feed']


@dataclass(frozen=True)
class Feed:
    """The recorded inputs of every step, in step order.

    Attributes
    ----------
    bag_dir : pathlib.Path
        The source bag.
    stamps : list of int
        t_k [ns], evenly spaced by ``period_ns``, on its grid.
    state, reference : list of bytes
        The CDR payloads of /plant/state and /reference stamped t_k.
    period_ns : int
        dt [ns].
    """

    bag_dir: Path
    stamps: list[int]
    state: list[bytes]
    reference: list[bytes]
    period_ns: int

    @property
    def rate(self) -> float:
        """1 / dt [Hz]."""
        return NS_PER_S / self.period_ns


def load_feed(path: PathLike) -> Feed:
    """Read and check the inputs a lockstep controller needs from a recorded bag.

    Raises
    ------
    BagError
        Naming the bag file and what is wrong: no stamp, a stamp twice, state and
        reference of different steps, fewer than two steps, an uneven or off-grid step.
    """
    with RunReader(path) as reader:
        bag_dir, mcap = reader.path, reader.mcap
        records = list(reader.raw([topics.STATE.name, topics.REFERENCE.name]))
    payloads = {}
    for name in (topics.STATE.name, topics.REFERENCE.name):
        by_stamp = {}
        for data in (record.data for record in records if record.topic == name):
            data = bytes(data)
            try:
                ns = stamp_ns_from_cdr(data)
            except ValueError:
                raise BagError(f'{mcap}: {name}: a message has no readable stamp') from None
            if ns in by_stamp:
                raise BagError(f'{mcap}: {name}: two messages stamped {seconds(ns):.9f} s')
            by_stamp[ns] = data
        payloads[name] = by_stamp
    state, reference = payloads[topics.STATE.name], payloads[topics.REFERENCE.name]
    if set(state) != set(reference):
        only = sorted(set(state) ^ set(reference))
        raise BagError(f'{mcap}: /plant/state and /reference differ in stamps (first: '
                       f'{seconds(only[0]):.9f} s); every step needs both')
    stamps = sorted(state)
    if len(stamps) < 2:
        raise BagError(f'{mcap}: needs at least two steps (has {len(stamps)})')
    periods = {b - a for a, b in zip(stamps, stamps[1:])}
    if len(periods) != 1:
        raise BagError(f'{mcap}: the state stamps are not evenly spaced (periods '
                       f'{sorted(periods)[:3]} ns ...); a lockstep controller needs one period')
    period = periods.pop()
    try:
        if period_ns(NS_PER_S / period) != period:
            raise ValueError
    except ValueError:
        raise BagError(f'{mcap}: the step period {period} ns is not 1 s / a rate') from None
    if stamps[0] % period:
        raise BagError(f'{mcap}: the first stamp {stamps[0]} ns is not on the {period} ns '
                       'grid')
    return Feed(bag_dir, stamps, [state[ns] for ns in stamps],
                [reference[ns] for ns in stamps], period)
