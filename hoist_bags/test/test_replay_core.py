"""The replay loop without ROS: pacing, /clock before each stamp, offset, loop."""

import time

import pytest

from hoist_msgs_py import contract as c
from hoist_bags.bag_reader import BagSource
from hoist_bags.bag_writer import header_stamp_ns, write_run
from hoist_bags.replay_node import ReplayError, replay, select_topics

from hoist_bags.synthetic import synthetic_run


class Pub:
    def __init__(self, name, log):
        self.name, self.log = name, log

    def publish(self, data):
        assert isinstance(data, bytes)
        self.log.append((time.monotonic(), self.name, header_stamp_ns(data)))


@pytest.fixture(scope='module')
def source(tmp_path_factory):
    path = tmp_path_factory.mktemp('core') / 'bag'
    write_run(path, synthetic_run(200))
    return BagSource(path)


def _run(source, topics, **kw):
    log = []
    pubs = {t: Pub(t.name, log) for t in topics}
    counts = replay(source, topics, pubs, Pub('/clock', log), **kw)
    return log, counts


def test_clock_precedes_each_stamp_and_pacing_follows_rate(source):
    topics = [c.RIG_MEASUREMENT, c.TDO_ESTIMATE]
    log, counts = _run(source, topics, rate=5.0, start_offset_s=0.0, loop=False)
    assert counts == {'rig/measurement': 200, 'tdo/estimate': 200, '/clock': 200}
    names = [n for _, n, _ in log]
    assert names[:3] == ['/clock', 'rig/measurement', 'tdo/estimate']
    for i in range(0, len(log), 3):
        assert log[i][1] == '/clock' and log[i][2] == log[i + 1][2] == log[i + 2][2]
    span = log[-1][0] - log[0][0]
    assert span == pytest.approx(0.199 / 5.0, abs=0.01)


def test_start_offset_and_loop(source):
    calls = {'n': 0}

    def ok():
        calls['n'] += 1
        return calls['n'] < 250                 # stop in the middle of the 3rd pass

    log, counts = _run(source, [c.RIG_MEASUREMENT], rate=50.0, start_offset_s=0.1,
                       loop=True, ok=ok)
    stamps = [s for _, n, s in log if n == 'rig/measurement']
    assert stamps[0] == c.stamp_to_ns(100) and stamps[99] == c.stamp_to_ns(199)
    assert stamps[100] == c.stamp_to_ns(100)   # the loop starts again at the offset
    assert 200 < counts['rig/measurement'] < 300       # stopped in the third pass


def test_topic_selection():
    available = [c.RIG_MEASUREMENT, c.RIG_APPLIED]
    assert select_topics(None, available) == available
    assert select_topics(['/hoist/rig/measurement', '/clock'], available) == [
        c.RIG_MEASUREMENT, c.CLOCK]
    with pytest.raises(ReplayError, match='tdo/estimate is not in the bag'):
        select_topics(['tdo/estimate'], available)
