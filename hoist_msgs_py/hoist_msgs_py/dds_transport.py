"""The DDS transport of every hoist process: UDP, never Fast DDS's shared-memory transport.

Why: a reader process killed with SIGKILL can die holding the inter-process mutex of its
shared-memory port. Every writer that then pushes a sample to that port waits in
``SharedMemManager::Port::try_push`` -> ``boost::interprocess::interprocess_mutex::lock()``
for the lock timeout Fast DDS is built with (1 s), inside ``publish()`` and with the GIL held
(docs/real-rig.md, Known limits of the host side). Over UDP a dead reader costs nothing. With
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` rmw_fastrtps (8.4) always adds the shared-memory
transport and ignores ``FASTDDS_BUILTIN_TRANSPORTS`` and any XML profile, so on one host this
module swaps ``LOCALHOST`` for an equivalent packaged profile (UDP on 127.0.0.1 only, unicast
discovery of the local participant ports, no multicast) under ``SYSTEM_DEFAULT``.

:func:`configure` is applied to the environment of every process the project starts
(:func:`hoist_experiments.graph_processes.graph_environment`) and by every node's ``main`` before
``rclpy.init`` (for nodes started by hand). It changes nothing when the user configured Fast DDS
(a profiles file, ``FASTDDS_BUILTIN_TRANSPORTS``, ``ROS_STATIC_PEERS``) or when
``HOIST_DDS_TRANSPORT=middleware`` asks for the middleware's own defaults (shared memory
included, with the stall above).

Pure module (no rclpy import): it only edits an environment mapping.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import MutableMapping, Optional

__all__ = ['TRANSPORT_ENV', 'PROFILE_ENV', 'configure', 'localhost_profile_path']

#: Environment variable choosing the policy: ``udp`` (default) or ``middleware``.
TRANSPORT_ENV = 'HOIST_DDS_TRANSPORT'
#: The Fast DDS variable naming an XML profiles file (Fast DDS 2.x also reads the FASTDDS_ one).
PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'
#: Variables by which a user configures Fast DDS's transports; any of them set: hands off.
_USER_CONFIG = (PROFILE_ENV, 'FASTDDS_DEFAULT_PROFILES_FILE', 'FASTDDS_BUILTIN_TRANSPORTS',
                'ROS_STATIC_PEERS', 'RMW_FASTRTPS_USE_QOS_FROM_XML')
_RANGE = 'ROS_AUTOMATIC_DISCOVERY_RANGE'


def localhost_profile_path() -> str:
    """Return the path of the packaged Fast DDS profile: UDP on the loopback interface only."""
    return str(Path(__file__).resolve().parent / 'dds' / 'localhost_udp.xml')


def configure(env: Optional[MutableMapping[str, str]] = None) -> str:
    """Set the DDS transport of a hoist process in ``env``; return what was chosen.

    Call before ``rclpy.init`` (or on the environment of a process about to be started).

    Parameters
    ----------
    env : MutableMapping[str, str], optional
        The environment to edit; default ``os.environ`` (this process).

    Returns
    -------
    str
        One line for the log: which transport the process will use and why.

    Raises
    ------
    ValueError
        If ``HOIST_DDS_TRANSPORT`` is neither ``udp`` nor ``middleware``.
    """
    env = os.environ if env is None else env
    policy = env.get(TRANSPORT_ENV, '').strip().lower() or 'udp'
    if policy not in ('udp', 'middleware'):
        raise ValueError(f'{TRANSPORT_ENV}={env[TRANSPORT_ENV]!r}: expected udp or middleware')
    if policy == 'middleware':
        return f'DDS transport: middleware defaults ({TRANSPORT_ENV}=middleware)'
    user = [k for k in _USER_CONFIG if env.get(k, '').strip()]
    if user:
        return f'DDS transport: as configured by {", ".join(user)}'
    discovery = env.get(_RANGE, '').strip().upper()
    if discovery == 'LOCALHOST':
        env[PROFILE_ENV] = localhost_profile_path()
        env[_RANGE] = 'SYSTEM_DEFAULT'
        return 'DDS transport: UDP on 127.0.0.1 (LOCALHOST without shared memory)'
    if discovery in ('', 'SUBNET'):
        env['FASTDDS_BUILTIN_TRANSPORTS'] = 'UDPv4'
        return 'DDS transport: UDPv4 (SUBNET without shared memory)'
    return f'DDS transport: middleware defaults ({_RANGE}={discovery})'
