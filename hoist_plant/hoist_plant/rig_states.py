"""The rig loop's states and the one table of their transitions (no rclpy, no numpy).

A state machine is an enum plus a transition table, as ros2_control's lifecycle is:
:class:`RigState` lists the states, :data:`TRANSITIONS` holds for each state the events it
takes and the state each one leads to, and :class:`RigStateMachine` refuses an event the table
does not list for the current state (:class:`RigTransitionError`), leaving the state as it
was. :data:`LIFECYCLE_STATES` maps the managed node's primary lifecycle states onto these.

What each state does on a tick and on a command is :class:`hoist_plant.rig_loop.RigLoop`'s
(the table of ``docs/architecture.md``, "The rig loop's states").
"""

from __future__ import annotations

from enum import Enum
from types import MappingProxyType
from typing import Mapping, Tuple

__all__ = ['RigState', 'RigEvent', 'TRANSITIONS', 'LIFECYCLE_STATES', 'RigStateMachine',
           'RigTransitionError']


class RigState(Enum):
    """The states of the rig loop."""

    #: Built; the backend not opened yet (a loop never configured opens at its first tick).
    OPEN = 'open'
    #: Backend open; no sample stepped or published, 0 V.
    INACTIVE = 'inactive'
    #: Activated, before sample 0: the graph's counts, ``rig/start``, the settle time.
    START = 'start'
    #: Publish y[k], step when the command stamped k comes (also a real-time warm-up).
    LOCKSTEP = 'lockstep'
    #: Step on the wall-clock tick of each sample with the newest command (0 V while faulted).
    REALTIME = 'realtime'
    #: Lock-step: a latched fault holds sample k at 0 V until a reset.
    FAULT = 'fault'
    #: The profile is complete; the backend closed.
    DONE = 'done'
    #: Ending: the node stays up ``exit_linger_s`` so the last messages are delivered.
    LINGER = 'linger'
    #: The process should end with :attr:`RigLoop.exit_code`.
    EXIT = 'exit'
    #: The backend released by its owner (lifecycle cleanup, shutdown, error).
    CLOSED = 'closed'


class RigEvent(Enum):
    """What moves the rig loop from one state to another."""

    CONFIGURE = 'configure'            # open the backend (lifecycle configure)
    ACTIVATE = 'activate'              # apply commands (lifecycle activate)
    DEACTIVATE = 'deactivate'          # back to 0 V (lifecycle deactivate)
    RUN_LOCKSTEP = 'run_lockstep'      # sample k in lock-step
    RUN_REALTIME = 'run_realtime'      # the wall-clock tick starts
    FAULT = 'fault'                    # lock-step: a fault latched at sample k
    RESET = 'reset'                    # the fault was reset: y[k] again
    FINISH = 'finish'                  # the profile's last sample was stepped
    LINGER = 'linger'                  # end after exit_linger_s
    EXIT = 'exit'                      # end now
    BACKEND_ERROR = 'backend_error'    # the backend failed: valves released, end now
    CLOSE = 'close'                    # the owner releases the backend


_S, _E = RigState, RigEvent
#: Every state but CLOSED: a backend error ends the run; the owner may close the loop.
_ANY = {_E.BACKEND_ERROR: _S.EXIT, _E.CLOSE: _S.CLOSED}
#: State -> {event: next state}: the one table of the rig loop's transitions.
TRANSITIONS: Mapping[RigState, Mapping[RigEvent, RigState]] = MappingProxyType({
    state: MappingProxyType(row) for state, row in {
        _S.OPEN: {_E.CONFIGURE: _S.INACTIVE, **_ANY},
        _S.INACTIVE: {_E.ACTIVATE: _S.START, _E.FINISH: _S.DONE, **_ANY},
        _S.START: {_E.RUN_LOCKSTEP: _S.LOCKSTEP, _E.RUN_REALTIME: _S.REALTIME,
                   _E.FINISH: _S.DONE, _E.DEACTIVATE: _S.INACTIVE, _E.EXIT: _S.EXIT, **_ANY},
        _S.LOCKSTEP: {_E.FAULT: _S.FAULT, _E.RUN_REALTIME: _S.REALTIME, _E.FINISH: _S.DONE,
                      _E.DEACTIVATE: _S.INACTIVE, **_ANY},
        _S.REALTIME: {_E.FINISH: _S.DONE, _E.LINGER: _S.LINGER, _E.EXIT: _S.EXIT,
                      _E.DEACTIVATE: _S.INACTIVE, **_ANY},
        _S.FAULT: {_E.RESET: _S.LOCKSTEP, _E.LINGER: _S.LINGER, _E.EXIT: _S.EXIT,
                   _E.DEACTIVATE: _S.INACTIVE, **_ANY},
        _S.DONE: {_E.LINGER: _S.LINGER, _E.EXIT: _S.EXIT, **_ANY},
        _S.LINGER: {_E.EXIT: _S.EXIT, **_ANY},
        _S.EXIT: {**_ANY},
        _S.CLOSED: {_E.BACKEND_ERROR: _S.EXIT},
    }.items()
})

#: Primary lifecycle state of the rig node -> the loop states it can hold the loop in. A
#: profile that ends (or a backend that fails) after a deactivation ends while inactive.
LIFECYCLE_STATES: Mapping[str, frozenset] = MappingProxyType({
    'unconfigured': frozenset({_S.OPEN, _S.CLOSED}),
    'inactive': frozenset({_S.INACTIVE, _S.DONE, _S.LINGER, _S.EXIT}),
    'active': frozenset({_S.START, _S.LOCKSTEP, _S.REALTIME, _S.FAULT, _S.DONE, _S.LINGER,
                         _S.EXIT}),
    'finalized': frozenset({_S.CLOSED}),
})


class RigTransitionError(RuntimeError):
    """An event the current state does not take (a defect of the caller, not bad input)."""


class RigStateMachine:
    """The current :class:`RigState`, changed only through :data:`TRANSITIONS`.

    Parameters
    ----------
    state : RigState
        The initial state.
    """

    def __init__(self, state: RigState = RigState.OPEN) -> None:
        self.state = state

    def can(self, event: RigEvent) -> bool:
        """Return whether the current state takes ``event``."""
        return event in TRANSITIONS[self.state]

    def target(self, event: RigEvent) -> RigState:
        """Return the state ``event`` leads to from the current one (the state unchanged).

        Raises
        ------
        RigTransitionError
            If the table has no such transition.
        """
        row = TRANSITIONS[self.state]
        nxt = row.get(event)
        if nxt is None:
            allowed = ', '.join(e.value for e in row) or 'none'
            raise RigTransitionError(
                f'rig loop: no transition {event.value!r} from state {self.state.value!r} '
                f'(it takes: {allowed})')
        return nxt

    def fire(self, event: RigEvent) -> RigState:
        """Take ``event``: move to the state the table gives and return it.

        Raises
        ------
        RigTransitionError
            If the table has no such transition (the state is left as it was).
        """
        self.state = self.target(event)
        return self.state

    def events(self) -> Tuple[RigEvent, ...]:
        """Return the events the current state takes, in the table's order."""
        return tuple(TRANSITIONS[self.state])
