"""Each package's ``__all__``: every name resolves to the object its module defines.

The checks run in a fresh interpreter started outside the repository: run from the repository
root, ``python -m pytest`` puts the root on ``sys.path`` first, where the ament package
directories (``hoist_control/`` holding ``hoist_control/``) shadow the installed packages as
namespace packages, so their ``__init__`` would never run.
"""

import subprocess
import sys

from layers import PACKAGES

_CHECK = """
import importlib
import sys
for pkg in {packages!r}:
    mod = importlib.import_module(pkg)
    assert mod.__file__ and mod.__file__.endswith('__init__.py'), (pkg, mod.__file__)
    assert mod.__all__ and len(set(mod.__all__)) == len(mod.__all__), pkg
    for name in mod.__all__:
        origin = importlib.import_module(mod._EXPORTS[name])
        assert getattr(mod, name) is getattr(origin, name), (pkg, name)
    assert set(mod.__all__) <= set(dir(mod)), pkg
    try:
        getattr(mod, 'no_such_name')
    except AttributeError as exc:
        assert 'has no attribute' in str(exc)
    else:
        raise AssertionError(pkg + ' invents attributes')
print('ok')
"""


def _python(code, cwd):
    return subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def test_every_exported_name_resolves(tmp_path):
    proc = _python(_CHECK.format(packages=PACKAGES), tmp_path)
    assert proc.returncode == 0 and proc.stdout.strip() == 'ok', proc.stderr


def test_importing_a_package_loads_nothing_heavy(tmp_path):
    code = ('import sys, hoist_msgs_py, hoist_plant, hoist_observers, hoist_control\n'
            'from hoist_control import CONTROLLERS, LABELS\n'
            "heavy = [m for m in ('rclpy', 'numba', 'matplotlib', 'hoist_control.controllers') "
            'if m in sys.modules]\n'
            'print(heavy, CONTROLLERS[0], LABELS["pi"])\n')
    proc = _python(code, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == '[] none PI'
