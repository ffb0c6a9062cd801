"""Runs across hosts: a launch prefix per role and the DDS discovery of the run.

A prefix is put in front of a role's command line, as ``prefix`` does in ros2 launch:
``ssh robot``, ``ip netns exec hostb``, ``taskset -c 1``. A prefixed cndsc node is stopped
through its stdin (:class:`cndsc_tools.supervision.Child`), because a prefix such as ssh passes
no signal on to the command it runs. Static peers (ROS_STATIC_PEERS) and the discovery range
(ROS_AUTOMATIC_DISCOVERY_RANGE) are Jazzy's discovery variables. A run that may leave the
machine (peers, or discovery on the subnet) gives every node the UDPv4-only Fast DDS profile:
hosts that share /dev/shm (namespaces, containers) would otherwise talk through shared memory
instead of the network.
"""

import ipaddress
import shlex
import shutil
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from cndsc_core import topics
from cndsc_tools.supervision import ExperimentError

__all__ = ['DISCOVERY_RANGES', 'TRANSPORT_VARIABLE', 'Network', 'parse_prefixes',
           'parse_peers']

#: ``--discovery`` value -> ROS_AUTOMATIC_DISCOVERY_RANGE.
DISCOVERY_RANGES = {'localhost': 'LOCALHOST', 'subnet': 'SUBNET'}
#: cndsc_runtime.dds gives a node the UDPv4-only profile when this is 'udp'.
TRANSPORT_VARIABLE = 'CNDSC_FASTDDS_TRANSPORT'


def _usage(message: str) -> ExperimentError:
    return ExperimentError(message, 2)


def parse_prefixes(items: Iterable[str]) -> dict[str, list[str]]:
    """``--prefix ROLE=CMD`` items -> {role: argv}; raises ExperimentError (exit 2) for an
    unknown or repeated role, an empty command or a program that is not found."""
    prefixes = {}
    for item in items:
        role, equals, command = item.partition('=')
        role = role.strip()
        if not equals or role not in topics.ROLES:
            raise _usage(f'--prefix: {item!r}: expected ROLE=CMD with ROLE one of '
                         f'{", ".join(topics.ROLES)}')
        if role in prefixes:
            raise _usage(f'--prefix: {role} is given twice')
        try:
            argv = shlex.split(command)
        except ValueError as error:
            raise _usage(f'--prefix: {item!r}: {error}') from None
        if not argv:
            raise _usage(f'--prefix: {role}: empty command')
        if shutil.which(argv[0]) is None:
            raise _usage(f'--prefix: {role}: {argv[0]}: command not found (or not executable)')
        prefixes[role] = argv
    return prefixes


def parse_peers(text: str) -> tuple[str, ...]:
    """``--peers IP[,IP...]`` -> tuple of IPv4 addresses; raises ExperimentError (exit 2)
    naming a bad one (Fast DDS takes the first IPv4 address of a peer)."""
    if not text:
        return ()
    peers = []
    for item in text.split(','):
        try:
            peers.append(str(ipaddress.IPv4Address(item.strip())))
        except ValueError:
            raise _usage(f'--peers: {item.strip()!r} is not an IPv4 address') from None
    return tuple(peers)


@dataclass(frozen=True)
class Network:
    """Where the roles run and how their participants find each other.

    Attributes
    ----------
    prefixes : dict
        Role -> argv put in front of that role's command.
    peers : tuple of str
        Static peers, IPv4 addresses (ROS_STATIC_PEERS).
    discovery : str
        'localhost' or 'subnet' (ROS_AUTOMATIC_DISCOVERY_RANGE).
    """

    prefixes: dict[str, list[str]] = field(default_factory=dict)
    peers: tuple[str, ...] = ()
    discovery: str = 'localhost'

    @classmethod
    def from_options(cls, prefixes: Iterable[str] = (), peers: str = '',
                     discovery: str = 'localhost') -> 'Network':
        """The checked options ``--prefix`` (items), ``--peers``, ``--discovery``; raises
        ExperimentError (exit 2) with one line naming the option."""
        if discovery not in DISCOVERY_RANGES:
            raise _usage(f'--discovery: must be one of {", ".join(DISCOVERY_RANGES)} '
                         f'(got {discovery!r})')
        return cls(parse_prefixes(prefixes), parse_peers(peers), discovery)

    @property
    def leaves_the_machine(self) -> bool:
        """Peers or subnet discovery: the run talks UDPv4 only (no shared memory)."""
        return bool(self.peers) or self.discovery != 'localhost'

    def environment(self, env: Mapping[str, str]) -> dict[str, str]:
        """``env`` (:func:`supervision.ros_environment`) with this discovery range, the static
        peers and, off the machine, the UDPv4-only profile."""
        env = dict(env, ROS_AUTOMATIC_DISCOVERY_RANGE=DISCOVERY_RANGES[self.discovery])
        env.pop(TRANSPORT_VARIABLE, None)
        env.pop('ROS_STATIC_PEERS', None)
        if self.peers:
            env['ROS_STATIC_PEERS'] = ';'.join(self.peers)
        if self.leaves_the_machine:
            env[TRANSPORT_VARIABLE] = 'udp'
        return env

    def command(self, role: str, argv: Sequence[str]) -> list[str]:
        """``argv`` of ``role`` behind its prefix (unchanged without one)."""
        return [*self.prefixes.get(role, ()), *argv]

    def summary(self) -> dict[str, Any]:
        """summary.json's ``network``."""
        return {'discovery': self.discovery, 'peers': list(self.peers),
                'prefixes': {role: shlex.join(argv) for role, argv in self.prefixes.items()},
                'fastdds_profile': 'udpv4' if self.leaves_the_machine else 'default'}
