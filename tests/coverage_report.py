"""Line coverage per package from the data `./ehs test --cov` collected (run by it).

coverage's own report lists files; what a reviewer asks is "which package is thin", so the
files' statements and misses are summed per top-level package, the lowest first.
"""
from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path

import coverage

FLOOR = 0.85  # the floor per package (a package below it is named, not failed)


def by_package(cov: coverage.Coverage, root: Path) -> dict[str, tuple[int, int]]:
    """{package: (statements, missed)} over every measured file under ``root``."""
    totals: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for name in cov.get_data().measured_files():
        path = Path(name)
        try:
            package = path.relative_to(root).parts[0]
        except ValueError:
            continue
        _, statements, _, missing, _ = cov.analysis2(name)
        totals[package][0] += len(statements)
        totals[package][1] += len(missing)
    return {k: (v[0], v[1]) for k, v in totals.items()}


def main(argv: list[str]) -> int:
    root = Path(argv[0]).resolve() if argv else Path.cwd()
    cov = coverage.Coverage(config_file=str(root / '.coveragerc'))
    cov.combine(keep=False)
    cov.save()
    rows = sorted(by_package(cov, root).items(), key=lambda kv: 1 - kv[1][1] / max(kv[1][0], 1))
    print(f'{"package":<20} {"lines":>7} {"missed":>7} {"covered":>8}')
    total_s = total_m = 0
    for package, (statements, missed) in rows:
        share = 1 - missed / max(statements, 1)
        flag = '' if share >= FLOOR else f'  below {FLOOR:.0%}'
        print(f'{package:<20} {statements:>7} {missed:>7} {share:>8.1%}{flag}')
        total_s, total_m = total_s + statements, total_m + missed
    print(f'{"all":<20} {total_s:>7} {total_m:>7} {1 - total_m / max(total_s, 1):>8.1%}')
    print('(files: python -m coverage report -m --rcfile .coveragerc; html: coverage html)')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
