"""The machine-wide domain allocator: one id per holder, across processes and checkouts."""

import os
import socket
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from hoist_msgs_py import domains
from hoist_msgs_py.domains import DOMAIN_IDS, DomainLeases, DomainsExhausted, allocate_domain

#: A child that leases N ids, prints them, and holds them until its stdin closes.
_HOLDER = """
import sys
from hoist_msgs_py.domains import allocate_domain
leases = [allocate_domain(wait_s=30) for _ in range(int(sys.argv[1]))]
print(' '.join(str(lease.domain_id) for lease in leases), flush=True)
sys.stdin.read()
"""


@pytest.fixture
def lock_dir(tmp_path, monkeypatch):
    monkeypatch.setenv(domains.LOCK_DIR_ENV, str(tmp_path / 'locks'))
    return tmp_path / 'locks'


def test_the_ids_are_valid_ros_domains_without_0_and_42():
    assert len(set(DOMAIN_IDS)) == len(DOMAIN_IDS) >= 100
    assert all(1 <= d <= 101 or 215 <= d <= 232 for d in DOMAIN_IDS)
    assert 0 not in DOMAIN_IDS and 42 not in DOMAIN_IDS


def test_processes_allocating_at_once_never_share_an_id(lock_dir):
    """Six processes started together, each holding eight ids: 48 distinct ids."""
    env = dict(os.environ, **{domains.LOCK_DIR_ENV: str(lock_dir)})
    kids = [subprocess.Popen([sys.executable, '-c', _HOLDER, '8'], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True, env=env) for _ in range(6)]
    try:
        held = [[int(x) for x in k.stdout.readline().split()] for k in kids]
    finally:
        for k in kids:
            k.stdin.close()
            k.wait(30)
    ids = [d for h in held for d in h]
    assert all(len(h) == 8 for h in held), held
    assert len(set(ids)) == len(ids) == 48, held
    assert set(ids) <= set(DOMAIN_IDS)


def test_a_released_or_dead_holder_frees_its_id(lock_dir):
    a = allocate_domain()
    b = allocate_domain()
    assert a.domain_id != b.domain_id
    a.release()
    assert not a.held
    c = allocate_domain()
    assert c.domain_id == a.domain_id               # the first free one again
    env = dict(os.environ, **{domains.LOCK_DIR_ENV: str(lock_dir)})
    kid = subprocess.Popen([sys.executable, '-c', _HOLDER, '1'], stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, text=True, env=env)
    taken = int(kid.stdout.readline())
    assert taken not in (b.domain_id, c.domain_id)
    kid.kill()                                       # SIGKILL: the kernel drops its lock
    kid.wait(10)
    d = allocate_domain()
    assert d.domain_id == taken
    for lease in (b, c, d):
        lease.release()


def test_an_id_whose_discovery_port_is_bound_is_skipped(lock_dir):
    """A participant that takes no lock (an older checkout) holds its domain's ports."""
    first = DOMAIN_IDS[0]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(('127.0.0.1', 7400 + 250 * first + 10))
        except OSError:
            pytest.skip(f'domain {first} is in use on this machine')
        with allocate_domain() as lease:
            assert lease.domain_id != first


def test_exhausted_names_the_directory(lock_dir, monkeypatch):
    monkeypatch.setattr(domains, 'DOMAIN_IDS', (DOMAIN_IDS[0],))
    with allocate_domain():
        with pytest.raises(DomainsExhausted, match=str(lock_dir)):
            allocate_domain(wait_s=0.3)


def test_leases_by_key_are_stable_until_released(lock_dir):
    leases = DomainLeases()
    a = leases['a']
    assert leases['a'] == a and leases['b'] != a and 'a' in leases
    leases.release_all()
    assert 'a' not in leases


def test_the_default_directory_is_shared_and_world_writable(monkeypatch):
    monkeypatch.delenv(domains.LOCK_DIR_ENV, raising=False)
    path = domains.lock_dir()
    assert path == Path(tempfile.gettempdir()) / 'ros-domain-locks'
    mode = stat.S_IMODE(path.stat().st_mode)
    assert mode == 0o1777 or path.stat().st_uid != os.getuid(), oct(mode)
