"""The package layers: every import in hybridgrasp points to its own package or one strictly below it."""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "hybridgrasp"
LAYERS = (
    ("errors", "config", "_version", "seeds"),
    ("storage",),
    ("sim",),
    ("logs",),
    ("policies", "viz"),
    ("collect", "datasets"),
    ("train",),
    ("evaluate",),
    ("bench",),
    ("cli", "__init__"),
)
LAYER = {name: i for i, names in enumerate(LAYERS) for name in names}


def package_of(module: str) -> str:
    """``hybridgrasp.logs.reader`` -> ``logs``; ``hybridgrasp`` itself -> ``__init__``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every hybridgrasp import in a file, top-level or inside a function."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "hybridgrasp"]
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "hybridgrasp":
            if node.module == "hybridgrasp":  # from hybridgrasp import x: x may be a package
                out += [(node.lineno, f"hybridgrasp.{a.name}") for a in node.names]
            else:
                out.append((node.lineno, node.module))
    return out


def arrows() -> list[tuple[str, int, str, str]]:
    """(file, line, from package, to package) of every import that leaves its package."""
    found = []
    for path in sorted(SRC.rglob("*.py")):
        relative = path.relative_to(SRC)
        here = relative.parts[0].removesuffix(".py") if len(relative.parts) > 1 or relative.stem != "__init__" \
            else "__init__"
        for line, module in imports(path):
            there = package_of(module)
            if there != here:
                found.append((str(relative), line, here, there))
    return found


def test_every_package_has_a_layer():
    packages = {p.name for p in SRC.iterdir() if p.is_dir() and (p / "__init__.py").is_file()}
    modules = {p.stem for p in SRC.glob("*.py")}
    assert packages | modules == set(LAYER)


def test_no_import_points_up_or_sideways():
    bad = [f"{file}:{line}: {a} -> {b}" for file, line, a, b in arrows() if LAYER[b] >= LAYER[a]]
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


@pytest.mark.parametrize("source, expected", [
    ("import hybridgrasp.sim.env\n", [(1, "hybridgrasp.sim.env")]),
    ("def f():\n    from hybridgrasp.train import hpg\n", [(2, "hybridgrasp.train")]),
    ("from hybridgrasp import logs, errors\n", [(1, "hybridgrasp.logs"), (1, "hybridgrasp.errors")]),
    ("import numpy\nfrom os import path\n", []),
])
def test_the_walk_finds_top_level_and_local_imports(tmp_path, source, expected):
    """The checker itself: it sees imports inside functions, so a lazy import cannot hide an arrow."""
    path = tmp_path / "m.py"
    path.write_text(source)
    assert imports(path) == expected


def module_graph() -> dict[str, set[str]]:
    """Each module of hybridgrasp and the modules of it that it imports, at the top or inside a function (an
    import of the package a module sits in does not count: that is how it reaches its siblings)."""
    names = {}
    for path in SRC.rglob("*.py"):
        parts = ("hybridgrasp", *path.relative_to(SRC).with_suffix("").parts)
        names[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = {}
    for name, path in names.items():
        graph[name] = set()
        for _, module in imports(path):
            for target in (module, module.rsplit(".", 1)[0]):
                if target in names and target != name and not name.startswith(target + "."):
                    graph[name].add(target)
                    break
    return graph


def test_no_import_circle_between_modules():
    graph, done, circles = module_graph(), set(), []

    def visit(node, path):
        if node in path:
            circles.append(path[path.index(node):] + [node])
            return
        if node in done:
            return
        for nxt in sorted(graph[node]):
            visit(nxt, path + [node])
        done.add(node)

    for node in sorted(graph):
        visit(node, [])
    assert not circles, " | ".join(" -> ".join(c) for c in circles[:3])


def test_no_function_is_longer_than_sixty_lines():
    long = [(path.relative_to(SRC), node.name, node.end_lineno - node.lineno + 1)
            for path in SRC.rglob("*.py") for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.end_lineno - node.lineno >= 60]
    assert not long, long
