"""``hoist-lifecycle``: drive a managed node's lifecycle (ros2cli's ``ros2 lifecycle``, small).

ros2cli is not installable here; this calls the standard lifecycle_msgs services of a
``rclpy.lifecycle`` / ``rclcpp_lifecycle`` node (``<node>/get_state``, ``<node>/change_state``,
``<node>/get_available_transitions``)::

    hoist-lifecycle rig get                 # print the state: unconfigured [1]
    hoist-lifecycle rig transitions         # the transitions available from it
    hoist-lifecycle rig configure           # then activate, deactivate, cleanup, shutdown

``NODE`` is resolved in ``--namespace`` (default ``/hoist``) unless it starts with ``/``.
After a transition the new state is printed. A transition the node refuses (a configure that
cannot reach the target, say) exits 1 and prints the cause the node publishes on its error
topic (``<node>/error``, :func:`error_topic`); a node that does not answer within
``--timeout`` exits 3; a usage error exits 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any, List, Optional, Sequence

from hoist_msgs_py import contract

__all__ = ['TRANSITIONS', 'build_parser', 'main', 'LifecycleClient', 'error_topic']

#: Transitions by label (lifecycle_msgs/msg/Transition; ``shutdown`` is taken from the state
#: the node is in, as ``ros2 lifecycle set`` does).
TRANSITIONS = ('configure', 'activate', 'deactivate', 'cleanup', 'shutdown')
EXIT_REFUSED = 1
EXIT_USAGE = 2
EXIT_NO_ANSWER = 3


def resolve(node: str, namespace: str) -> str:
    """Return the fully qualified name of ``node`` in ``namespace``."""
    if node.startswith('/'):
        return node.rstrip('/')
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    return f'{ns}/{node}'


class LifecycleClient:
    """Clients of one node's lifecycle services, on a node of the caller's.

    Parameters
    ----------
    node : rclpy.node.Node
        The caller's node (its executor is spun while waiting).
    executor : rclpy.executors.Executor
        The executor ``node`` is added to.
    target : str
        Fully qualified name of the managed node.
    """

    def __init__(self, node: Any, executor: Any, target: str) -> None:
        from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState

        self.node = node
        self.executor = executor
        self.target = target
        self._get = node.create_client(GetState, f'{target}/get_state')
        self._change = node.create_client(ChangeState, f'{target}/change_state')
        self._transitions = node.create_client(GetAvailableTransitions,
                                               f'{target}/get_available_transitions')

    def _call(self, client: Any, request: Any, timeout_s: float) -> Optional[Any]:
        t_end = time.monotonic() + timeout_s
        while not client.service_is_ready():
            if time.monotonic() > t_end:
                return None
            self.executor.spin_once(timeout_sec=0.05)
        future = client.call_async(request)
        while not future.done():
            if time.monotonic() > t_end:
                return None
            self.executor.spin_once(timeout_sec=0.05)
        return future.result()

    def get_state(self, timeout_s: float) -> Optional[Any]:
        """Return the lifecycle_msgs/State, or None if the node did not answer."""
        from lifecycle_msgs.srv import GetState

        res = self._call(self._get, GetState.Request(), timeout_s)
        return None if res is None else res.current_state

    def available_transitions(self, timeout_s: float) -> Optional[List[Any]]:
        """Return the TransitionDescription list, or None if the node did not answer."""
        from lifecycle_msgs.srv import GetAvailableTransitions

        res = self._call(self._transitions, GetAvailableTransitions.Request(), timeout_s)
        return None if res is None else list(res.available_transitions)

    def change_state(self, label: str, timeout_s: float) -> Optional[bool]:
        """Request the transition ``label``; its success, None if the node did not answer."""
        from lifecycle_msgs.srv import ChangeState

        req = ChangeState.Request()
        req.transition.label = label
        res = self._call(self._change, req, timeout_s)
        return None if res is None else bool(res.success)


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser of ``hoist-lifecycle``."""
    p = argparse.ArgumentParser(
        prog='hoist-lifecycle',
        description='Drive the lifecycle of a managed node (the rig: rig_driver, rig_sim) '
                    'through its lifecycle_msgs services.')
    p.add_argument('node', help="node name, e.g. 'rig' (resolved in --namespace) or '/hoist/rig'")
    p.add_argument('command', choices=('get', 'transitions') + TRANSITIONS,
                   help='get: print the state; transitions: the available ones; '
                        'else request that transition')
    p.add_argument('--namespace', default=contract.DEFAULT_NAMESPACE,
                   help='namespace of a relative node name (default '
                        f'{contract.DEFAULT_NAMESPACE})')
    p.add_argument('--timeout', type=float, default=30.0,
                   help='longest wait for the node to answer, s (a configure may wait for a '
                        "target's handshake; default 30)")
    return p


def error_topic(target: str) -> str:
    """Return the error topic of the managed node ``target`` (``<node>/error``).

    The rig's is :data:`hoist_msgs_py.contract.RIG_ERROR` (``rig/error`` in its namespace):
    why it is in error, empty while it is not, latched.
    """
    return f'{target}/{contract.RIG_ERROR.name.rsplit("/", 1)[-1]}'


class _ErrorWatch:
    """The error texts the managed node publishes (``<node>/error``, latched), in order."""

    def __init__(self, node: Any, target: str) -> None:
        from std_msgs.msg import String

        from hoist_msgs_py.ros_qos import qos_profile

        self.seen: List[str] = []
        node.create_subscription(String, error_topic(target),
                                 lambda msg: self.seen.append(str(msg.data)),
                                 qos_profile(contract.RIG_ERROR.qos))

    def cause_after(self, n: int, executor: Any, wait_s: float) -> str:
        """Return the cause of a refusal: the newest non-empty text after the first ``n`` seen.

        Waits up to ``wait_s`` for one (the node sends it before its answer, but on another
        connection), then takes what else is queued (the latched text of an earlier refusal
        may come first); without one, the newest non-empty text seen at all, else ``''``.
        """
        t_end = time.monotonic() + wait_s
        while time.monotonic() < t_end and not any(self.seen[n:]):
            executor.spin_once(timeout_sec=0.05)
        executor.spin_once(timeout_sec=0.05)
        texts = [text for text in self.seen if text]
        return texts[-1] if texts else ''


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``hoist-lifecycle``; return the exit status (0, or 1, 2, 3 as the docstring says)."""
    args = build_parser().parse_args(argv)
    if not (args.timeout > 0):
        print('hoist-lifecycle: --timeout must be > 0', file=sys.stderr)
        return EXIT_USAGE
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from hoist_msgs_py import dds_transport

    dds_transport.configure()
    target = resolve(args.node, args.namespace)
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node('hoist_lifecycle', start_parameter_services=False)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        client = LifecycleClient(node, executor, target)
        watch = _ErrorWatch(node, target)
        n_seen = 0
        if args.command == 'transitions':
            items = client.available_transitions(args.timeout)
            if items is None:
                print(f'hoist-lifecycle: {target} did not answer within {args.timeout:g} s '
                      '(is it running, in this ROS_DOMAIN_ID?)', file=sys.stderr)
                return EXIT_NO_ANSWER
            for t in items:
                print(f'{t.transition.label} [{t.transition.id}]: {t.start_state.label} -> '
                      f'{t.goal_state.label}')
            return 0
        if args.command != 'get':
            n_seen = len(watch.seen)
            ok = client.change_state(args.command, args.timeout)
            if ok is None:
                print(f'hoist-lifecycle: {target} did not answer {args.command} within '
                      f'{args.timeout:g} s', file=sys.stderr)
                return EXIT_NO_ANSWER
        state = client.get_state(args.timeout)
        if state is None:
            print(f'hoist-lifecycle: {target} did not answer within {args.timeout:g} s '
                  '(is it running, in this ROS_DOMAIN_ID?)', file=sys.stderr)
            return EXIT_NO_ANSWER
        if args.command != 'get' and not ok:
            # the node's error topic names the cause
            cause = watch.cause_after(n_seen, executor, 3.0)
            why = f': {cause}' if cause else ''
            print(f'hoist-lifecycle: {target} refused {args.command}{why}; state '
                  f'{state.label} [{state.id}]', file=sys.stderr)
            return EXIT_REFUSED
        print(f'{state.label} [{state.id}]')
        return 0
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
