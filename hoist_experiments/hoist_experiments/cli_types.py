"""What the lab's command lines share: integer arguments in a range, and the priors.

:func:`int_in` makes an ``argparse`` ``type``: a bad value gives the tool's usage and
``<name> must be <rule> (got <value>)``. :func:`parse_with_priors` is how the tools that draw
rigs start.
"""

from __future__ import annotations

import argparse
from typing import Any, Callable, Optional, Sequence, Tuple

__all__ = ['int_in', 'parse_with_priors']


def int_in(name: str, low: int, high: Optional[int] = None) -> Callable[[str], int]:
    """Return a parser of an integer in ``low..high`` (no ``high``: at least ``low``).

    The rule in the error is "a positive integer" for ``low`` 1, "a non-negative integer" for
    ``low`` 0 (no ``high``), else "an integer in low..high".
    """
    if high is not None:
        rule = f'an integer in {low}..{high}'
    else:
        rule = {0: 'a non-negative integer', 1: 'a positive integer'}.get(
            low, f'an integer >= {low}')

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{name} must be {rule} (got {text!r})') from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f'{name} must be {rule} (got {value})')
        return value
    parse.__name__ = name.lstrip('-').replace('-', '_')
    return parse


def parse_with_priors(parser: argparse.ArgumentParser,
                      argv: Optional[Sequence[str]]) -> Tuple[argparse.Namespace, Any]:
    """Parse ``argv``, make SIGTERM and SIGHUP stop as Ctrl-C does, and load ``--priors``.

    The start of the tools that draw rigs (``hoist-sweep``, ``hoist-calibrate``): a bad
    priors file is a usage error naming it. Returns ``(args, priors)``.
    """
    from hoist_experiments.graph_processes import stop_on_signals
    from hoist_experiments.priors import PriorsError, load_priors

    args = parser.parse_args(argv)
    stop_on_signals()           # SIGTERM / SIGHUP: the clean stop of Ctrl-C (workers closed)
    try:
        priors = load_priors(args.priors)
    except PriorsError as exc:
        parser.error(f'--priors: {exc}')
    return args, priors
