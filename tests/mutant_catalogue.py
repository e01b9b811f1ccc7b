"""The mutant catalogue (tests/mutants.yaml): one-line breaks of the code and the tests that
must fail on each. ``./ehs bench mutants`` applies them; tests/test_mutant_catalogue.py keeps
the catalogue in step with the code (every line before still there once, every test named)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

CATALOGUE = Path(__file__).with_name('mutants.yaml')
FIELDS = ('name', 'area', 'file', 'before', 'after', 'effect', 'tests')


class CatalogueError(ValueError):
    """The catalogue file is malformed (names the entry and the field)."""


@dataclass(frozen=True)
class Mutant:
    """One line of ``file`` (relative to the checkout) replaced: ``before`` by ``after``."""

    name: str
    area: str      # what it breaks: metrics, law, kalman, supervisor, pso, bags, ...
    file: str
    before: str    # the whole line, indentation included
    after: str
    effect: str    # what a user would see
    tests: tuple[str, ...]  # pytest node ids, at least one of which must fail

    def apply(self, text: str) -> str:
        """``text`` (the file's) with the line replaced; :class:`CatalogueError` unless the
        line before stands in it exactly once, whole."""
        lines = text.split('\n')
        if lines.count(self.before) != 1:
            raise CatalogueError(f'{self.name}: the line before is not in {self.file} once')
        return '\n'.join(self.after if line == self.before else line for line in lines)


def load_catalogue(path: Path = CATALOGUE) -> list[Mutant]:
    """The catalogue's mutants, in its order; :class:`CatalogueError` on a bad entry."""
    raw = yaml.safe_load(path.read_text())
    if not isinstance(raw, list):
        raise CatalogueError(f'{path}: must be a list of mutants')
    out: list[Mutant] = []
    for i, entry in enumerate(raw):
        if not isinstance(entry, dict) or set(entry) != set(FIELDS):
            raise CatalogueError(f'{path}: entry {i} must have exactly the fields '
                                 f'{", ".join(FIELDS)}')
        tests = entry['tests']
        if not (isinstance(tests, list) and tests and all(isinstance(t, str) for t in tests)):
            raise CatalogueError(f'{path}: {entry["name"]}: tests must be a list of node ids')
        if entry['before'] == entry['after']:
            raise CatalogueError(f'{path}: {entry["name"]}: after is the line before')
        out.append(Mutant(**{**entry, 'tests': tuple(tests)}))
    names = [m.name for m in out]
    if len(set(names)) != len(names):
        raise CatalogueError(f'{path}: mutant names repeat')
    return out
