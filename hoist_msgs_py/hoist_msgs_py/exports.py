"""Lazy re-exports for the package ``__init__`` files (PEP 562 module ``__getattr__``).

Each package of the project offers its public API at the top (``from hoist_control import
Gains``), but importing a package must stay cheap and must not pull in numba or rclpy: the bag
analysis imports ``hoist_experiments.metrics`` on a machine without the control stack, and the
science cores import without ROS. So a package ``__init__`` names its exports in a table
(name -> module) and :func:`lazy_exports` imports a module only when one of its names is first
read. This is what scipy and numpy do for their submodules.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable, Dict, List, Mapping, Tuple

__all__ = ['lazy_exports']


def lazy_exports(package: str, table: Mapping[str, str], namespace: Dict[str, Any]
                 ) -> Tuple[Callable[[str], Any], Callable[[], List[str]]]:
    """Return the ``__getattr__`` and ``__dir__`` of a package exporting ``table`` lazily.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    table : mapping
        Exported name -> module that defines it.
    namespace : dict
        The package's ``globals()``; a name once read is cached there.
    """
    def __getattr__(name: str) -> Any:
        try:
            module = table[name]
        except KeyError:
            raise AttributeError(f'module {package!r} has no attribute {name!r}') from None
        value = getattr(importlib.import_module(module), name)
        namespace[name] = value
        return value

    def __dir__() -> List[str]:
        return sorted(set(namespace) | set(table))

    return __getattr__, __dir__
