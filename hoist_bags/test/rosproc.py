"""Process helpers of the bag system tests (own ROS domains, localhost discovery)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
BIN = Path(sys.executable).parent
FAKE_GRAPH = HERE / 'fake_graph.py'


def ros_env(domain_id: int) -> dict:
    """Return an environment isolated on ``domain_id`` (leased by the caller from
    :func:`hoist_msgs_py.domains.allocate_domain`: the tests' ``domain_id`` fixture)."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    return env


class Procs:
    """Processes a test started; every one is stopped at the end (SIGINT, then SIGKILL)."""

    def __init__(self, env: dict, log_dir: Path) -> None:
        self.env = env
        self.log_dir = Path(log_dir)
        self.procs = []

    def start(self, argv, name):
        log = open(self.log_dir / f'{name}.log', 'w')
        p = subprocess.Popen([str(a) for a in argv], stdout=log, stderr=subprocess.STDOUT,
                             env=self.env, cwd=str(self.log_dir))
        log.close()
        p.log = self.log_dir / f'{name}.log'
        self.procs.append(p)
        return p

    def recorder(self, output, *params, name='recorder'):
        args = [BIN / 'recorder', '--ros-args', '-p', f'output:={output}']
        for p in params:
            args += ['-p', p]
        return self.start(args, name)

    def fake_graph(self, samples, wait=1, name='fake_graph'):
        return self.start([sys.executable, FAKE_GRAPH, '--samples', samples,
                           '--wait-subscribers', wait], name)

    @staticmethod
    def output(p) -> str:
        return p.log.read_text(errors='replace')

    def stop(self, p, sig=signal.SIGINT, timeout=15.0) -> int:
        if p.poll() is None:
            p.send_signal(sig)
        return p.wait(timeout)

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


def wait_for(cond, timeout_s: float, what: str) -> None:
    """Poll ``cond`` every 10 ms; raise AssertionError naming ``what`` on timeout."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.01)
    raise AssertionError(f'timed out after {timeout_s} s waiting for {what}')


def published_by(log_text: str, wall_ns: int) -> int:
    """Return an upper bound of the samples the fake graph had published at ``wall_ns``.

    The fake graph prints its count every 50 samples; the first count printed at or after
    ``wall_ns`` bounds what was out before that instant (conservative for recovery ratios).
    """
    counts = []
    for line in log_text.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] in ('published', 'done') and int(parts[2]) >= wall_ns:
            counts.append(int(parts[1]))
    if not counts:
        raise AssertionError('the fake graph printed no count after the instant asked for')
    return min(counts)
