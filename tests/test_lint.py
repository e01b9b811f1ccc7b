"""The code passes ruff (config in ruff.toml) and mypy (config in mypy.ini)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_is_clean() -> None:
    paths = [str(p) for p in sorted(ROOT.glob('ehs_*/ehs_*'))] + ['tests', 'bench']
    out = subprocess.run([sys.executable, '-m', 'ruff', 'check', *paths], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


PACKAGES = sorted(p.name for p in ROOT.glob('ehs_*') if (p / p.name / '__init__.py').exists())


def test_mypy_is_clean() -> None:
    """Every package type-checks (config in mypy.ini: strict on the ROS-free cores)."""
    args = [arg for p in PACKAGES for arg in ('-p', p)]
    out = subprocess.run([sys.executable, '-m', 'mypy', *args], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr


def test_every_ros_free_module_is_strict_under_mypy() -> None:
    """mypy.ini's strict section names exactly the ROS-free cores of tests/test_layers.py."""
    import configparser

    from test_layers import ROS_FREE
    ini = configparser.ConfigParser()
    ini.read(ROOT / 'mypy.ini')
    strict = [s for s in ini.sections()
              if ini[s].getboolean('disallow_untyped_defs', fallback=False)]
    assert len(strict) == 1, strict
    named = set(strict[0].removeprefix('mypy-').split(','))
    assert named == set(ROS_FREE), (sorted(set(ROS_FREE) - named), sorted(named - set(ROS_FREE)))
