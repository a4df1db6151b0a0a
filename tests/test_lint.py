"""Linters as tests: flake8 (99 columns, single quotes, numpy docstrings) over the project."""

import pathlib
import subprocess
import sys

from layers import PACKAGES

ROOT = pathlib.Path(__file__).resolve().parents[1]
TARGETS = [*PACKAGES, 'tests', 'bench']


def test_flake8_clean():
    result = subprocess.run([sys.executable, '-m', 'flake8', *TARGETS], cwd=ROOT,
                            capture_output=True, text=True)
    assert result.returncode == 0, 'flake8 found problems:\n' + result.stdout + result.stderr


def test_every_package_is_ament_python():
    for pkg in PACKAGES:
        root = ROOT / pkg
        xml = (root / 'package.xml').read_text()
        assert '<package format="3">' in xml, pkg
        assert '<build_type>ament_python</build_type>' in xml, pkg
        assert (root / 'resource' / pkg).is_file(), pkg
        assert f'install_scripts=$base/lib/{pkg}' in (root / 'setup.cfg').read_text(), pkg
        assert (root / 'test').is_dir(), pkg


def test_no_test_or_bench_fixes_its_ros_domain():
    """Every test and bench that starts nodes leases its domain (hoist_msgs_py.domains): a
    fixed ``ROS_DOMAIN_ID`` (or ``domain_id=``) literal would cross-talk with another checkout
    testing on the same machine. A line that starts no node says so (``# starts no node``)."""
    import re

    fixed = re.compile(r"""ROS_DOMAIN_ID['"\]]*\s*[=:,]\s*['"]?\d+|domain_id\s*=\s*\d+""")
    found = []
    for top in ('tests', 'bench', *(f'{p}/test' for p in PACKAGES)):
        for path in sorted((ROOT / top).rglob('*.py')):
            for no, line in enumerate(path.read_text().splitlines(), 1):
                if fixed.search(line) and '# starts no node' not in line:
                    found.append(f'{path.relative_to(ROOT)}:{no}: {line.strip()}')
    assert not found, 'fixed domain ids:\n' + '\n'.join(found)
