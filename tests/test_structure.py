"""One job per room: no function of the packages over 80 lines or 12 parameters, and no import
circle between the modules of a package (imports inside functions and under TYPE_CHECKING
count: a circle hidden by a late import is still two modules that need each other).

Read from the source (``ast``), like tests/test_layers.py, whose module index it uses.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest
from test_layers import MODULES, _imports

pytestmark = pytest.mark.pure

MAX_LINES = 80
MAX_PARAMETERS = 12


def _functions(tree: ast.Module) -> list[tuple[str, int, int]]:
    """(qualified name, lines, parameters) of every function; ``self``/``cls`` not counted."""
    out = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                a = child.args
                names = [x.arg for x in (*a.posonlyargs, *a.args, *a.kwonlyargs)]
                count = len(names) + (a.vararg is not None) + (a.kwarg is not None)
                if names and names[0] in ('self', 'cls'):
                    count -= 1
                lines = (child.end_lineno or child.lineno) - child.lineno + 1
                out.append((f'{prefix}{child.name}', lines, count))
                visit(child, f'{prefix}{child.name}.')
            elif isinstance(child, ast.ClassDef):
                visit(child, f'{prefix}{child.name}.')
    visit(tree, '')
    return out


def _too_big(path: Path) -> list[str]:
    return [f'{name}: {lines} lines, {params} parameters'
            for name, lines, params in _functions(ast.parse(path.read_text()))
            if lines > MAX_LINES or params > MAX_PARAMETERS]


@pytest.mark.parametrize('module', sorted(MODULES))
def test_no_function_is_over_80_lines_or_12_parameters(module: str) -> None:
    big = _too_big(MODULES[module])
    assert not big, f'{module}: split these (a record for the arguments, a step each): {big}'


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm: a
    dozen lines, where a graph library would be a dependency for one test)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _import_graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    return {m: {n for n in _imports(m, p) if n in modules and n != m}
            for m, p in modules.items()}


def test_no_import_circle_between_modules() -> None:
    circles = _circles(_import_graph(MODULES))
    assert not circles, f'modules that import each other (move what both need down): {circles}'


def test_the_checks_find_a_circle_and_a_long_function(tmp_path: Path) -> None:
    """The checkers themselves: a circle of three modules, a function of 81 lines and one of
    13 parameters are found; a method's ``self`` is not a parameter."""
    files = {}
    for name, target in (('a', 'b'), ('b', 'c'), ('c', 'a'), ('d', 'a')):
        files[f'pkg.{name}'] = path = tmp_path / f'{name}.py'
        path.write_text(f'def f():\n    from pkg.{target} import x\n')
    assert _circles(_import_graph(files)) == [['pkg.a', 'pkg.b', 'pkg.c']]
    long = tmp_path / 'long.py'
    long.write_text('def f():\n' + '    x = 1\n' * 80
                    + 'class C:\n    def g(self, ' + ', '.join(f'a{i}' for i in range(12))
                    + '):\n        pass\n    def h(self, ' + ', '.join(f'a{i}' for i in range(13))
                    + '):\n        pass\n')
    assert _too_big(long) == ['f: 81 lines, 0 parameters', 'C.h: 2 lines, 13 parameters']
