"""The rig's start conditions: counts, rig/start, settle time, timeout."""

from hoist_plant.start_gate import GO, TIMEOUT, WAIT, StartGate


def test_counts_then_the_settle_time_then_go():
    g = StartGate(measurement_subscribers=2, command_publishers=1, settle_s=0.25)
    g.begin(0.0)
    assert g.check(1, 1, 0.125) == WAIT and g.label == 'waiting for graph'
    assert g.check(2, 1, 0.25) == WAIT                 # met: settling from 0.25
    assert g.check(1, 1, 0.375) == WAIT                # lost: the settle time starts again
    assert g.check(2, 1, 0.5) == WAIT and g.check(2, 1, 0.625) == WAIT
    assert g.check(2, 1, 0.75) == GO


def test_hold_waits_for_the_release_and_settles_meanwhile():
    g = StartGate(settle_s=0.1, hold=True, timeout_s=1.0)
    g.begin(0.0)
    assert g.check(0, 0, 0.5) == WAIT and g.label == 'waiting for rig/start'
    g.release()
    assert g.check(0, 0, 0.7) == GO                    # settled while held


def test_the_timeout_names_what_was_missing():
    g = StartGate(measurement_subscribers=1, command_publishers=3, timeout_s=0.5)
    g.begin(10.0)
    assert g.check(0, 2, 10.5) == WAIT
    assert g.check(0, 2, 10.51) == TIMEOUT
    assert g.message == ('graph not connected after 0.5 s: measurement has 0 of 1 '
                         'subscriptions, valve command 2 of 3 publishers')
    g = StartGate(hold=True, timeout_s=0.5)
    g.begin(0.0)
    assert g.check(0, 0, 0.6) == TIMEOUT and 'nobody called rig/start' in g.message
    g = StartGate()                                    # 0: wait for ever
    g.begin(0.0)
    assert g.check(0, 0, 1e6) == GO
    g = StartGate(measurement_subscribers=1)
    g.begin(0.0)
    assert g.check(0, 0, 1e6) == WAIT
