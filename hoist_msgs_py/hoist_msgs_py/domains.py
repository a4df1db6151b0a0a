"""One allocator of ROS domain ids for every graph on this machine: a file lock per id.

Two graphs on one host hear each other if their ``ROS_DOMAIN_ID`` matches (localhost
discovery isolates hosts, not checkouts). :func:`allocate_domain` takes an exclusive
``fcntl.flock`` on ``<lock dir>/domain-<id>.lock`` for the first free id of
:data:`DOMAIN_IDS` and holds it until the lease is released or its process ends (the kernel
drops the lock of a dead process, so a crash leaks nothing). Every checkout uses the same lock
directory, :func:`lock_dir`, so two checkouts' test sessions and graph runners never share an
id. An id whose discovery port is already bound on this host (a participant that does not take
the lock) is skipped too.

No rclpy and no test dependency: the graph runner
(:func:`hoist_experiments.graph_processes.pick_domain_id`) and the test suite
(``tests/conftest.py``) both import it.
"""

from __future__ import annotations

import errno
import os
import socket
import tempfile
import time
from pathlib import Path
from typing import Dict, Hashable, Iterable, Optional, Tuple

__all__ = ['DOMAIN_IDS', 'LOCK_DIR_ENV', 'DomainLease', 'DomainLeases', 'DomainsExhausted',
           'allocate_domain', 'lock_dir', 'port_in_use']

#: The ids handed out, in the order tried: 215-232 first (valid on Linux, above the ephemeral
#: port range, rarely chosen by hand), then 10-101 without 42. 0-9 and 42 are people's choices.
DOMAIN_IDS: Tuple[int, ...] = tuple(range(215, 233)) + tuple(
    d for d in range(10, 102) if d != 42)
#: Environment variable that moves the lock directory (all users of one machine must agree).
LOCK_DIR_ENV = 'HOIST_DOMAIN_LOCK_DIR'
#: Longest wait for a free id before :class:`DomainsExhausted`, s.
WAIT_S = 120.0
#: How many participant ports of a domain are probed for use (participant ids 0..n-1).
PROBED_PARTICIPANTS = 4


class DomainsExhausted(RuntimeError):
    """Every id of :data:`DOMAIN_IDS` stayed taken for the whole wait."""


def lock_dir() -> Path:
    """Return the lock directory, created world-writable (sticky) if missing.

    ``$HOIST_DOMAIN_LOCK_DIR`` if set, else ``<system temp dir>/ros-domain-locks``: shared by
    every checkout and user of the machine, like the domains themselves.
    """
    path = Path(os.environ.get(LOCK_DIR_ENV) or Path(tempfile.gettempdir()) / 'ros-domain-locks')
    try:
        path.mkdir(mode=0o1777, parents=True)
        os.chmod(path, 0o1777)          # mkdir's mode is cut by the umask
    except FileExistsError:
        pass
    return path


def port_in_use(port: int) -> bool:
    """Return True if UDP ``port`` cannot be bound on this host (someone holds it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(('0.0.0.0', port))
        except OSError as exc:
            return exc.errno == errno.EADDRINUSE
    return False


def _discovery_ports(domain_id: int) -> Iterable[int]:
    """Return the RTPS metatraffic unicast ports of the first participants of a domain."""
    base = 7400 + 250 * domain_id
    return (base + 10 + 2 * p for p in range(PROBED_PARTICIPANTS))


class DomainLease:
    """An exclusive hold on one domain id; released by :meth:`release` or process exit."""

    def __init__(self, domain_id: int, fd: int, path: Path) -> None:
        self.domain_id = domain_id
        self.path = path
        self._fd: Optional[int] = fd

    @property
    def held(self) -> bool:
        """True until released."""
        return self._fd is not None

    def release(self) -> None:
        """Drop the lock (idempotent); the id may be handed out again at once."""
        if self._fd is not None:
            os.close(self._fd)          # closing the only descriptor drops the flock
            self._fd = None

    def __enter__(self) -> 'DomainLease':
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __repr__(self) -> str:
        return f'DomainLease({self.domain_id}, held={self.held})'


def _try_lock(directory: Path, domain_id: int) -> Optional[DomainLease]:
    import fcntl

    path = directory / f'domain-{domain_id}.lock'
    try:    # without O_CREAT first: fs.protected_regular refuses it on others' files
        fd = os.open(path, os.O_RDWR | os.O_CLOEXEC)
    except FileNotFoundError:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        except OSError:
            return None
    except OSError:                     # another user's file we may not open: taken
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    try:
        os.fchmod(fd, 0o666)            # the next user may be someone else
    except OSError:
        pass
    if any(port_in_use(p) for p in _discovery_ports(domain_id)):
        os.close(fd)                    # in use by a participant that took no lock
        return None
    os.ftruncate(fd, 0)
    os.write(fd, f'{os.getpid()}\n'.encode('ascii'))
    return DomainLease(domain_id, fd, path)


def allocate_domain(exclude: Iterable[int] = (), wait_s: float = WAIT_S,
                    directory: Optional[Path] = None) -> DomainLease:
    """Return a lease on the first free id of :data:`DOMAIN_IDS` (not in ``exclude``).

    Waits (polling every 0.2 s) up to ``wait_s`` while every id is taken.

    Raises
    ------
    DomainsExhausted
        If no id became free within ``wait_s``.
    """
    skip = set(exclude)
    where = lock_dir() if directory is None else Path(directory)
    t_end = time.monotonic() + wait_s
    while True:
        for domain_id in DOMAIN_IDS:
            if domain_id in skip:
                continue
            lease = _try_lock(where, domain_id)
            if lease is not None:
                return lease
        if time.monotonic() >= t_end:
            raise DomainsExhausted(f'all {len(DOMAIN_IDS)} ROS domain ids locked in {where} '
                                   f'(or their ports in use) for {wait_s:g} s')
        time.sleep(0.2)


class DomainLeases:
    """Domain ids by key, each leased at its first use and held until released.

    ``leases['conformance'] -> 217``, the same id for that key until :meth:`release_all` or
    the end of the process.
    """

    def __init__(self) -> None:
        self._leases: Dict[Hashable, DomainLease] = {}

    def __getitem__(self, key: Hashable) -> int:
        lease = self._leases.get(key)
        if lease is None or not lease.held:
            lease = self._leases[key] = allocate_domain()
        return lease.domain_id

    def __contains__(self, key: Hashable) -> bool:
        return key in self._leases and self._leases[key].held

    def release_all(self) -> None:
        """Release every lease (their ids may be handed out again)."""
        for lease in self._leases.values():
            lease.release()
        self._leases.clear()
