"""The mutant catalogue stays applicable: each line before is in its file once, each named test
exists, and it covers the areas a reviewer would break (./ehs bench mutants runs them)."""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
from mutant_catalogue import CATALOGUE, CatalogueError, Mutant, load_catalogue

ROOT = Path(__file__).resolve().parents[1]
AREAS = {'metrics', 'reference', 'law', 'kalman', 'measured', 'supervisor', 'watchdog', 'pso',
         'optimizers', 'robust', 'score', 'session log', 'bags', 'replay', 'parameters',
         'parameter files', 'identification', 'screening', 'rig protocol', 'plant',
         'realtime loop', 'C device'}

pytestmark = pytest.mark.pure


def test_every_mutant_applies_to_one_line_and_names_tests_that_exist() -> None:
    mutants = load_catalogue()
    assert len(mutants) >= 40
    assert AREAS <= {m.area for m in mutants}, AREAS - {m.area for m in mutants}
    for m in mutants:
        # (valid once applied: a mutant breaks behaviour, not the import or the build)
        mutated = m.apply((ROOT / m.file).read_text())
        if m.file.endswith('.c'):
            out = subprocess.run(['cc', '-std=c99', '-fsyntax-only', '-I',
                                  str(ROOT / 'ehs_device' / 'include'), '-x', 'c', '-'],
                                 input=mutated, capture_output=True, text=True)
            assert out.returncode == 0, (m.name, out.stderr)
        else:
            compile(mutated, m.file, 'exec')
        for node in m.tests:
            path, _, func = node.partition('::')
            assert (ROOT / path).is_file(), f'{m.name}: no {path}'
            if func:
                name = func.split('[')[0]
                text = (ROOT / path).read_text()
                assert re.search(rf'^def {re.escape(name)}\(', text, re.M), f'{m.name}: {node}'


def test_a_malformed_entry_is_refused_naming_it(tmp_path: Path) -> None:
    bad = tmp_path / 'mutants.yaml'
    bad.write_text(CATALOGUE.read_text().replace('  effect:', '  effects:', 1))
    with pytest.raises(CatalogueError, match='entry 0 must have exactly the fields'):
        load_catalogue(bad)


def test_a_mutant_replaces_its_whole_line_once_or_is_refused() -> None:
    m = Mutant('m', 'metrics', 'f.py', '    x = 1', '    x = 2', 'x is 2', ('t',))
    assert m.apply('a\n    x = 1\nb\n') == 'a\n    x = 2\nb\n'
    for text in ('a\n        x = 1\n', '    x = 1\n    x = 1\n'):  # part of a line; twice
        with pytest.raises(CatalogueError, match='not in f.py once'):
            m.apply(text)
