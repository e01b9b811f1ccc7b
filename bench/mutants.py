"""Do the tests catch a wrong line? Apply each mutant of tests/mutants.yaml in a scratch copy
of the checkout (never the working tree), run the tests it names there, print caught/survived.

A mutant is one line changed as a reviewer would break it (tests/mutants.yaml says what a user
would see). Caught: a named test failed (pytest exit 1). Survived: they all passed, so no test
guards that line. Error: the mutant did not apply, or pytest could not run the named tests
(exit 2-5): the catalogue is out of date. Exit status 0 only when every mutant run is caught.

Mutants of a module with numba functions run on a cold numba cache (about a minute more):
numba's cache does not notice that a function a cached caller inlined has changed.

Run: ./ehs bench mutants [--only NAME[,NAME...]] [--list] [--keep]
     (about 20-30 minutes for the whole catalogue on 2 cores; not part of the suite)
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tests'))

from mutant_catalogue import CATALOGUE, CatalogueError, Mutant, load_catalogue  # noqa: E402

# Not copied into the scratch checkout: the environment (shared, read-only use), build output,
# recorded data.
SKIP = {'.git', '.venv', 'build', 'install', 'log', 'bags', '.mypy_cache', '.ruff_cache',
        '.pytest_cache', '.hypothesis'}


def scratch_copy(dest: Path) -> None:
    """The checkout's sources (with their numba caches and modification times) into ``dest``."""
    def ignore(directory: str, names: list[str]) -> set[str]:
        return SKIP & set(names) if Path(directory) == ROOT else set()
    shutil.copytree(ROOT, dest, ignore=ignore, symlinks=True, copy_function=shutil.copy2)


def package_roots(checkout: Path) -> list[str]:
    """The import roots of the checkout's Python packages (``ehs_x/`` holding ``ehs_x/``)."""
    return sorted(str(p) for p in checkout.glob('ehs_*') if (p / p.name / '__init__.py').exists())


def build_c_device(source: Path, build: Path, prefix: Path) -> bool:
    """Configure, build and install the C device library of ``source`` into ``prefix``."""
    for cmd in (['cmake', '-S', str(source), '-B', str(build),
                 f'-DCMAKE_INSTALL_PREFIX={prefix}'],
                ['cmake', '--build', str(build)], ['cmake', '--install', str(build)]):
        if subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode:
            return False
    return True


def run_mutant(m: Mutant, keep: bool) -> tuple[str, float, str]:
    """(outcome, seconds, detail) of one mutant."""
    t0 = time.monotonic()
    tmp = Path(tempfile.mkdtemp(prefix=f'ehs-mutant-{m.name}-'))
    checkout = tmp / 'checkout'
    try:
        scratch_copy(checkout)
        target = checkout / m.file
        text = target.read_text()
        try:
            target.write_text(m.apply(text))
        except CatalogueError as exc:
            return 'error', time.monotonic() - t0, str(exc)
        if '@njit' in text:  # a cold cache: a stale inlined copy would hide the change
            for f in checkout.rglob('*.nb[ic]'):
                f.unlink()
        env = dict(os.environ)
        if target.suffix in ('.c', '.h'):  # the C device: built from the copy, found first
            prefix = tmp / 'install'
            if not build_c_device(checkout / 'ehs_device', tmp / 'build', prefix / 'ehs_device'):
                return 'error', time.monotonic() - t0, 'the mutated C library did not build'
            env['COLCON_PREFIX_PATH'] = os.pathsep.join([str(prefix),
                                                         env.get('COLCON_PREFIX_PATH', '')])
        env['PYTHONPATH'] = os.pathsep.join([*package_roots(checkout),
                                             env.get('PYTHONPATH', '')])
        env['EHS_ROOT'] = str(checkout)
        log = tmp / 'pytest.log'
        with log.open('wb') as out:
            # In a session of its own: a broken scheduling line that renices "its" session's
            # scheduling group renices the mutant run's, not the caller's terminal.
            rc = subprocess.run([sys.executable, '-m', 'pytest', '-n', '0', '-x', '-q', '-p',
                                 'no:cacheprovider', *m.tests], cwd=checkout, env=env,
                                stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True).returncode
        tail = log.read_text(errors='replace').strip().splitlines()[-1:]
        outcome = {0: 'SURVIVED', 1: 'caught'}.get(rc, 'error')
        return outcome, time.monotonic() - t0, (tail[0] if tail else f'pytest exit {rc}')
    finally:
        if keep:
            print(f'    kept: {tmp}', flush=True)
        else:
            shutil.rmtree(tmp, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--only', help='comma-separated mutant names')
    ap.add_argument('--list', action='store_true', help='list the catalogue and exit')
    ap.add_argument('--keep', action='store_true', help="keep each mutant's scratch copy")
    a = ap.parse_args()
    mutants = load_catalogue(CATALOGUE)
    if a.only:
        wanted = a.only.split(',')
        unknown = sorted(set(wanted) - {m.name for m in mutants})
        if unknown:
            print(f'error: no mutant named {", ".join(unknown)} (./ehs bench mutants --list)',
                  file=sys.stderr)
            return 2
        mutants = [m for m in mutants if m.name in wanted]
    if a.list:
        for m in mutants:
            print(f'{m.name:34s} {m.area:16s} {m.file}')
        return 0
    print(f'{len(mutants)} mutants, each in a scratch copy of {ROOT}', flush=True)
    counts: dict[str, int] = {}
    t0 = time.monotonic()
    for i, m in enumerate(mutants, 1):
        outcome, secs, detail = run_mutant(m, a.keep)
        counts[outcome] = counts.get(outcome, 0) + 1
        print(f'[{i:2d}/{len(mutants)}] {outcome:8s} {secs:6.1f} s  {m.name:34s} {detail}',
              flush=True)
    print(f'{counts.get("caught", 0)} caught, {counts.get("SURVIVED", 0)} survived, '
          f'{counts.get("error", 0)} errors of {len(mutants)} in {time.monotonic() - t0:.0f} s')
    return 0 if counts.get('caught', 0) == len(mutants) else 1


if __name__ == '__main__':
    sys.exit(main())
