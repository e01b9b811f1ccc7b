"""The code passes ruff (config in ruff.toml)."""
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
