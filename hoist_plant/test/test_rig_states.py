"""The rig loop's state table, transition by transition, and its lifecycle mapping."""

import itertools
import re
from pathlib import Path

import pytest

from hoist_plant.rig_states import (LIFECYCLE_STATES, TRANSITIONS, RigEvent, RigState,
                                    RigStateMachine, RigTransitionError)

PAIRS = list(itertools.product(RigState, RigEvent))


@pytest.mark.parametrize('state,event', PAIRS, ids=[f'{s.value}-{e.value}' for s, e in PAIRS])
def test_every_state_event_pair_reaches_the_table_s_target_or_is_refused(state, event):
    m = RigStateMachine(state)
    target = TRANSITIONS[state].get(event)
    assert m.can(event) is (target is not None)
    if target is not None:
        assert m.target(event) is target and m.state is state      # target() only looks
        assert m.fire(event) is target and m.state is target
        return
    with pytest.raises(RigTransitionError) as err:
        m.fire(event)
    assert m.state is state                                        # left as it was
    text = str(err.value)
    assert repr(event.value) in text and repr(state.value) in text
    assert all(e.value in text for e in TRANSITIONS[state])        # what it would take
    with pytest.raises(RigTransitionError):
        m.target(event)
    assert m.state is state


def test_the_table_has_a_row_for_every_state_and_only_states_and_events():
    assert set(TRANSITIONS) == set(RigState)
    for row in TRANSITIONS.values():
        assert all(isinstance(e, RigEvent) and isinstance(t, RigState) for e, t in row.items())
    assert RigStateMachine(RigState.START).events() == tuple(TRANSITIONS[RigState.START])
    assert RigStateMachine().state is RigState.OPEN


def test_the_table_cannot_be_changed_at_run_time():
    with pytest.raises(TypeError):
        TRANSITIONS[RigState.EXIT][RigEvent.RESET] = RigState.LOCKSTEP
    with pytest.raises(TypeError):
        TRANSITIONS[RigState.EXIT] = {}


def _reachable(start):
    seen, todo = {start}, [start]
    while todo:
        for nxt in TRANSITIONS[todo.pop()].values():
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def test_every_state_is_reachable_and_every_run_can_end():
    assert _reachable(RigState.OPEN) == set(RigState)
    for state in RigState:
        assert RigState.EXIT in _reachable(state), state      # a backend error at least
    for state in set(RigState) - {RigState.CLOSED}:
        assert TRANSITIONS[state][RigEvent.BACKEND_ERROR] is RigState.EXIT
        assert TRANSITIONS[state][RigEvent.CLOSE] is RigState.CLOSED
    assert TRANSITIONS[RigState.CLOSED] == {RigEvent.BACKEND_ERROR: RigState.EXIT}


def test_every_loop_state_belongs_to_a_lifecycle_state():
    assert set(LIFECYCLE_STATES) == {'unconfigured', 'inactive', 'active', 'finalized'}
    assert set().union(*LIFECYCLE_STATES.values()) == set(RigState)


# lifecycle transition: (from, to, the loop's event); shutdown and error close the backend
LIFECYCLE_TRANSITIONS = [('unconfigured', 'inactive', RigEvent.CONFIGURE),
                         ('inactive', 'active', RigEvent.ACTIVATE),
                         ('active', 'inactive', RigEvent.DEACTIVATE),
                         ('inactive', 'unconfigured', RigEvent.CLOSE),
                         ('unconfigured', 'finalized', RigEvent.CLOSE),
                         ('inactive', 'finalized', RigEvent.CLOSE),
                         ('active', 'finalized', RigEvent.CLOSE)]


@pytest.mark.parametrize('before,after,event', LIFECYCLE_TRANSITIONS)
def test_a_lifecycle_transition_keeps_the_loop_in_its_goal_s_states(before, after, event):
    """Every loop state of the lifecycle state that takes the loop's event lands in the goal's
    states; a state that does not take it is one where the node leaves the loop alone (its
    method is a no-op there) and must already be one of the goal's. Configure builds a fresh
    loop (OPEN) for a closed one."""
    takers = [s for s in LIFECYCLE_STATES[before] if event in TRANSITIONS[s]]
    assert takers, (before, event)
    for state in LIFECYCLE_STATES[before]:
        if state is RigState.CLOSED and event is RigEvent.CONFIGURE:
            state = RigState.OPEN
        if event in TRANSITIONS[state]:
            assert TRANSITIONS[state][event] in LIFECYCLE_STATES[after], (state, event)
        else:
            assert state in LIFECYCLE_STATES[after], (state, event)


def _doc_section():
    doc = (Path(__file__).resolve().parents[2] / 'docs' / 'architecture.md').read_text()
    return doc.split("## The rig loop's states", 1)[1].split('\n## ', 1)[0]


def test_the_table_in_docs_architecture_is_the_code_s():
    rows = {}
    for line in _doc_section().splitlines():
        cells = [c.strip() for c in line.strip().strip('|').split('|')]
        if len(cells) == 3 and re.fullmatch(r'`\w+`', cells[0]):
            pairs = re.findall(r'`(\w+)`: `(\w+)`', cells[2])
            rows[RigState(cells[0].strip('`'))] = {RigEvent(e): RigState(t) for e, t in pairs}
    for state, row in rows.items():
        if state is not RigState.CLOSED:
            row.update({RigEvent.BACKEND_ERROR: RigState.EXIT, RigEvent.CLOSE: RigState.CLOSED})
        else:
            row[RigEvent.BACKEND_ERROR] = RigState.EXIT
    assert rows == {s: dict(r) for s, r in TRANSITIONS.items()}


def test_the_lifecycle_table_in_docs_architecture_is_the_code_s():
    rows = {}
    for line in _doc_section().splitlines():
        cells = [c.strip() for c in line.strip().strip('|').split('|')]
        if len(cells) == 2 and cells[0] in LIFECYCLE_STATES:
            rows[cells[0]] = frozenset(RigState(v) for v in re.findall(r'`(\w+)`', cells[1]))
    assert rows == dict(LIFECYCLE_STATES)
