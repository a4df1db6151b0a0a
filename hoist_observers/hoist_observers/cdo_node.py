"""The ``cdo`` node: the coupled disturbance observer (13)-(15) on the rig's measurements.

On every ``RIG_MEASUREMENT`` sample y[k] it calls :meth:`hoist_observers.cdo.Cdo.update` and
publishes ``CDO_ESTIMATE`` (d_hat_h1, d_hat_h2) stamped with the measurement's stamp. The
intake, publication and diagnostics are those of :class:`hoist_observers.tdo_node.ObserverNode`.
See ``docs/nodes.md``.
"""

from __future__ import annotations

import sys
from typing import Any, Optional, Sequence

from hoist_msgs_py import contract
from hoist_msgs_py.contract import CDO_ESTIMATE
from hoist_msgs_py.node_runtime import ParameterRuleError, array_rule, declare, run_node
from hoist_observers.tdo_node import ObserverNode


def hurwitz_rule(values: Any) -> Optional[str]:
    """Rule of ``gain_matrix``: 4 finite values whose matrix A makes -A Hurwitz.

    The rule itself is :func:`hoist_observers.cdo.hurwitz_violation` (one spelling).
    """
    from hoist_observers.cdo import hurwitz_violation

    return array_rule(4, None)(values) or hurwitz_violation(values)


class CdoNode(ObserverNode):
    """The ``cdo`` node (see the module docstring and ``docs/nodes.md``)."""

    status_spec = contract.CDO_STATUS

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('cdo', CDO_ESTIMATE, **kwargs)

    def build_core(self) -> Any:
        """Declare ``gain_matrix`` and return the CDO core."""
        from hoist_observers.cdo import Cdo, CdoParams

        default = [float(v) for row in CdoParams().gain_matrix for v in row]
        a = declare(self, 'gain_matrix', default,
                    'CDO gain matrix A = [k_d11, k_d12, k_d21, k_d22] of (13)-(15), row-major, '
                    '1/s', rule=hurwitz_rule,
                    constraints='4 values; every eigenvalue of A has a positive real part',
                    read_only=True)
        try:
            params = CdoParams(gain_matrix=((a[0], a[1]), (a[2], a[3])))
            return Cdo(self.design, params, self.dt_s)
        except ValueError as exc:
            raise ParameterRuleError(f"parameter 'gain_matrix' refused by the CDO: {exc}") \
                from None


def main(args: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``cdo`` console script (the Jazzy talker idiom); the exit status."""
    return run_node('cdo', CdoNode, args)


if __name__ == '__main__':
    sys.exit(main())
