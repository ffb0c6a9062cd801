"""The Fast DDS profile every node process runs with (heartbeat 0.5 s; UDPv4 only for a run
across hosts), unless the user gave one."""

import os
from pathlib import Path

__all__ = ['FASTDDS_PROFILE', 'FASTDDS_UDP_PROFILE', 'TRANSPORT_VARIABLE', 'PROFILE_VARIABLES',
           'use_fastdds_profile']

#: The Fast DDS profile of every node's writers (heartbeat 0.5 s instead of 3 s).
FASTDDS_PROFILE = Path(__file__).with_name('fastdds_profile.xml')
#: The profile of a run across hosts: FASTDDS_PROFILE's writers, UDPv4 as the only transport.
FASTDDS_UDP_PROFILE = Path(__file__).with_name('fastdds_udp_profile.xml')
#: 'udp' (set by the orchestrator for a run that leaves the machine): FASTDDS_UDP_PROFILE.
TRANSPORT_VARIABLE = 'CNDSC_FASTDDS_TRANSPORT'
#: Environment variables by which the user gives Fast DDS a profile of their own.
PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def use_fastdds_profile():
    """Give Fast DDS FASTDDS_PROFILE, or FASTDDS_UDP_PROFILE when TRANSPORT_VARIABLE is 'udp'
    (before rclpy.init), unless the user set a profile."""
    if not any(os.environ.get(name) for name in PROFILE_VARIABLES):
        udp = os.environ.get(TRANSPORT_VARIABLE) == 'udp'
        os.environ[PROFILE_VARIABLES[0]] = str(FASTDDS_UDP_PROFILE if udp else FASTDDS_PROFILE)
