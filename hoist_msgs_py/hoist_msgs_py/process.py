"""What a node process does when it refuses to start."""

from __future__ import annotations

import os
import sys
from typing import NoReturn


def refuse_and_exit(label: str, message: str, code: int) -> NoReturn:
    """Print why a node refused to start (``<label>: <message>`` on stderr) and end at once.

    The half-built node is not destroyed and rclpy is not shut down: tearing down a Fast DDS
    participant just created can livelock (docs/real-rig.md, Known limits of the host side).
    The process holds nothing else to release, and its peers see it leave.

    Parameters
    ----------
    label : str
        The executable's name, e.g. ``'tdo'``.
    message : str
        Why, naming the parameter and the rule it breaks.
    code : int
        The exit status.
    """
    print(f'{label}: {message}', file=sys.stderr, flush=True)
    sys.stdout.flush()
    os._exit(code)
