"""The sample-time grid every part of cndsc shares: t_k = k · dt in integer nanoseconds.

Times travel as integer nanoseconds, so every node derives the same stamp for step k; the
core computes in float seconds. No ROS import: nodes, bags and tools all use this module.
"""

from typing import TYPE_CHECKING, Any, overload

from cndsc_core import cdr
from cndsc_core.checks import ParameterError

if TYPE_CHECKING:
    import numpy as np

__all__ = ['NS_PER_S', 'CONTROL_TIMEOUT_STEPS', 'MAX_CONTROL_TIMEOUT_STEPS',
           'period_ns',
           'seconds', 'stamp_ns', 'stamp_ns_from_cdr']

NS_PER_S = 1_000_000_000

#: Default real-time watchdog [periods] (the plant's control_timeout_steps): DSC-PE on
#: example 1 in the in-process loop tracks under a constant control delay of up to 16 ms and
#: diverges from 17 ms; 10 periods (10 ms at 1 kHz) stops a starved loop before that.
CONTROL_TIMEOUT_STEPS = 10
#: The plant's range of control_timeout_steps.
MAX_CONTROL_TIMEOUT_STEPS = 1_000_000


def period_ns(rate_hz: float, parameter: str = 'rate') -> int:
    """Sample period in integer ns; the rate must divide one second into whole ns."""
    if not rate_hz > 0:
        raise ParameterError(f'{parameter}: must be > 0 Hz (got {rate_hz})')
    period = NS_PER_S / rate_hz
    if abs(period - round(period)) > 1e-6:
        raise ParameterError(
            f'{parameter}: 1 s / {rate_hz} Hz is not a whole number of nanoseconds; '
            'choose a rate that divides 1e9 (e.g. 250, 500, 1000, 2000)')
    return int(round(period))


@overload
def seconds(ns: int) -> float: ...


@overload
def seconds(ns: 'np.ndarray') -> 'np.ndarray': ...


def seconds(ns: 'int | np.ndarray') -> 'float | np.ndarray':
    """Float seconds of integer nanoseconds (the core's time), of one or of an array."""
    return ns * 1e-9


def stamp_ns(time: Any) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time: anything with ``sec`` and
    ``nanosec`` (an rclpy message or a decoded bag message)."""
    return time.sec * NS_PER_S + time.nanosec


def stamp_ns_from_cdr(data: bytes | memoryview) -> int:
    """The first time [ns] of a serialized message that begins with a builtin_interfaces/Time:
    the header.stamp of a message with a std_msgs/Header, or a rosgraph_msgs/Clock.

    Reads the little-endian CDR directly (4-byte encapsulation, then int32 sec, uint32
    nanosec), so a reader that needs only the stamp skips deserialization.
    """
    if len(data) < 12 or data[1] != 1:
        raise ValueError('not a little-endian CDR message with a header')
    sec, nanosec = cdr.STAMP.unpack_from(data, cdr.BODY)
    return sec * NS_PER_S + nanosec
