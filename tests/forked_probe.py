"""An entry point for tests/test_forked.py to fork: says what the fork sees, exits 3."""
from __future__ import annotations

import os
import sys

from ehs_episodes import forked


def main() -> int:
    print(f'argv {" ".join(sys.argv)}; FORKED_PROBE={os.environ.get("FORKED_PROBE")}; '
          f'may fork nodes: {forked.available()}')
    print('to stderr', file=sys.stderr)
    return 3
