"""The house's import graph: no module imports one that imports it back (a reader can learn each
from those below it), and OUT's storage package is layered from the bottom up."""

from __future__ import annotations

import ast
from pathlib import Path

import wsvdcurate

PACKAGE = Path(wsvdcurate.__file__).parent


def _modules() -> dict[str, Path]:
    found = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        found[".".join(parts)] = path
    return found


def _imports(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Each module's imports of the package's modules: at the top, in functions and under
    TYPE_CHECKING alike (a reader follows them all). `from pkg import name` counts as the
    module pkg.name where that is one, else as pkg."""
    graph = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    parts = package.split(".")
                    target = ".".join(parts[:len(parts) - node.level + 1]
                                      + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                subs = {f"{target}.{a.name}" for a in node.names} & modules.keys()
                found |= subs | ({target} if len(subs) < len(node.names) else set())
            elif isinstance(node, ast.Import):
                found |= {a.name for a in node.names}
        graph[name] = (found & modules.keys()) - {name}
    return graph


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan's algorithm)."""
    order: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles = []

    def visit(module: str) -> None:
        order[module] = low[module] = len(order)
        stack.append(module)
        for other in graph[module]:
            if other not in order:
                visit(other)
                low[module] = min(low[module], low[other])
            elif other in stack:
                low[module] = min(low[module], order[other])
        if low[module] == order[module]:
            group = []
            while True:
                top = stack.pop()
                group.append(top)
                if top == module:
                    break
            if len(group) > 1:
                circles.append(sorted(group))

    for module in sorted(graph):
        if module not in order:
            visit(module)
    return circles


def test_no_module_imports_one_that_imports_it_back():
    graph = _imports(_modules())
    assert "wsvdcurate.out.base" in graph and graph["wsvdcurate.run.schedule"]  # it parsed
    assert _circles(graph) == []
    # what the check would have said of the storage modules as they were: one circle
    assert _circles({"store": {"objectstore", "frame_shards", "manifest"},
                     "objectstore": {"store", "frame_shards", "storage"},
                     "frame_shards": {"store"}, "manifest": {"store"}, "storage": set()}) == [
        ["frame_shards", "manifest", "objectstore", "store"]]


def test_outs_storage_is_one_package_layered_from_the_bottom_up():
    graph = _imports(_modules())
    inside = {m: {d.removeprefix("wsvdcurate.") for d in deps}
              for m, deps in graph.items()
              if m == "wsvdcurate.out" or m.startswith("wsvdcurate.out.")}
    assert set(inside) == {f"wsvdcurate.out{m}" for m in
                           ("", ".layout", ".base", ".local", ".remote", ".shards")}
    assert inside["wsvdcurate.out.layout"] == set()
    assert inside["wsvdcurate.out.base"] <= {"out.layout", "manifest", "outputs"}
    for store in ("local", "shards"):
        assert inside[f"wsvdcurate.out.{store}"] <= {"out.base", "out.layout", "manifest",
                                                     "outputs"}, store
    assert inside["wsvdcurate.out.remote"] <= {"out.base", "out.layout", "outputs", "remote"}
    # the inputs' side (URLs, input objects) and the contract know nothing of OUT's storage
    assert graph["wsvdcurate.remote"] == set()
    assert graph["wsvdcurate.manifest"] == set()
    assert not (PACKAGE / "store.py").exists() and not (PACKAGE / "objectstore.py").exists()
