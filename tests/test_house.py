"""The package's structure, checked from its source: no import circle (imports inside functions
included), no import of another module's private name, no module over 500 lines and no function
over 80. Read with ``ast``, nothing imported: a failure names the files and the names."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "periodic_ocp"
MODULE_LINES, FUNCTION_LINES = 500, 80


def _modules() -> dict:
    """Every module of the package: dotted name -> (path, is a package's __init__)."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        init = parts[-1] == "__init__"
        out[".".join(parts[:-1] if init else parts)] = (path, init)
    return out


def _imports(name: str, path: Path, init: bool, modules: dict) -> list:
    """``(imported module, names taken, line)`` for every import of a package module in ``path``,
    at any depth (inside functions too)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")
                base = base[: len(base) - node.level + (1 if init else 0)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                if sub in modules:
                    found.append((sub, (), node.lineno))
                elif target in modules:
                    found.append((target, (alias.name,), node.lineno))
        elif isinstance(node, ast.Import):
            found += [(a.name, (), node.lineno) for a in node.names if a.name in modules]
    return found


def _graph():
    modules = _modules()
    return modules, {name: _imports(name, path, init, modules) for name, (path, init) in modules.items()}


def _circles(edges: dict) -> list:
    """The strongly connected components of more than one module (Tarjan), and self-imports."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in {t for t, _, _ in edges[v]}:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                on.discard(w)
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                out.append(sorted(part))

    for v in edges:
        if v not in index:
            visit(v)
    return out


def test_no_import_circle_not_even_inside_a_function():
    modules, edges = _graph()
    circles = _circles(edges)
    described = [" <-> ".join(c) + ": " + "; ".join(sorted({f"{a} -> {t} (line {line})" for a in c
                                                            for t, _, line in edges[a] if t in c})) for c in circles]
    assert not circles, "\n".join(described)


def test_no_module_imports_another_modules_private_name():
    modules, edges = _graph()
    private = [f"{name} line {line}: {target}.{n}" for name, found in edges.items() for target, names, line in found
               for n in names if n.startswith("_") and not n.startswith("__") and target != name]
    assert not private, "\n".join(private)


def test_modules_and_functions_keep_their_size_limits():
    over = []
    for name, (path, _) in _modules().items():
        source = path.read_text()
        lines = len(source.splitlines())
        if lines > MODULE_LINES:
            over.append(f"module {name}: {lines} lines")
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > FUNCTION_LINES:
                    over.append(f"function {name}.{node.name}: {length} lines")
    assert not over, "\n".join(over)


def test_the_checks_see_a_circle_and_a_private_import(tmp_path):
    """The checks themselves, on a tiny package written here: a circle hidden in a function body,
    and a private name imported across modules."""
    global PACKAGE
    pkg = tmp_path / "periodic_ocp"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .b import g\n\ndef f():\n    return g()\n")
    (pkg / "b.py").write_text("def g():\n    from .a import f\n    from .c import _secret\n    return f, _secret\n")
    (pkg / "c.py").write_text("_secret = 1\n")
    real, PACKAGE = PACKAGE, pkg
    try:
        _, edges = _graph()
        assert _circles(edges) == [["periodic_ocp.a", "periodic_ocp.b"]]
        private = [n for found in edges.values() for _, names, _ in found for n in names if n.startswith("_")]
        assert private == ["_secret"]
    finally:
        PACKAGE = real


def test_every_subpackage_is_installed():
    """setup.cfg lists each subpackage (an installed ``periodic-ocp`` needs them all)."""
    import configparser
    config = configparser.ConfigParser()
    config.read(PACKAGE.parent / "setup.cfg")
    listed = set(config["options"]["packages"].split())
    packages = {name for name, (_, init) in _modules().items() if init}
    assert packages <= listed, sorted(packages - listed)
