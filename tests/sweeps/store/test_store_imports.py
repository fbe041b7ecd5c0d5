"""The import graph of granjam and sweeps has no circle; the store package imports nothing of sweeps
above it, and sweeps.attributes (pure tables) imports nothing of sweeps at all.

The graph is read from the source (ast): an edge A -> B for every `import B` / `from B import x`
in A (x itself where it is a module); edges of imports inside functions (deferred imports)
count too. A package's __init__ importing its own submodules is no circle: the submodules'
implicit import of their parent package is not an edge.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
PACKAGES = ("granjam", "sweeps")


def module_name(file: Path) -> str:
    parts = list(file.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """{module: modules of granjam and sweeps it imports}."""
    files = [f for package in PACKAGES for f in (ROOT / package).rglob("*.py")]
    modules = {module_name(f): f for f in files}
    graph = {}
    for name, file in modules.items():
        package = name if file.name == "__init__.py" else name.rpartition(".")[0]
        edges = set()
        for node in ast.walk(ast.parse(file.read_text(), str(file))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(anchor + ([base] if base else []))
                targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                           for alias in node.names]
            else:
                continue
            for target in targets:
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    edges.add(target)
        graph[name] = edges
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component of more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_granjam_and_sweeps_have_no_import_circle():
    assert cycles(import_graph()) == []


def test_no_import_circle_runs_through_the_store_the_lock_or_the_attribute_tables():
    ours = ("sweeps.store", "sweeps.lock", "sweeps.attributes")
    assert [c for c in cycles(import_graph()) if any(m == o or m.startswith(o + ".") for m in c for o in ours)] == []


def test_the_store_imports_only_granjam_the_lock_the_spec_and_the_attribute_tables():
    graph = import_graph()
    allowed = {"sweeps.lock", "sweeps.spec", "sweeps.attributes"}
    for name, edges in graph.items():
        if name == "sweeps.store" or name.startswith("sweeps.store."):
            above = {e for e in edges if e.startswith("sweeps") and not e.startswith("sweeps.store")}
            assert above <= allowed, (name, above - allowed)
    assert not {e for e in graph["sweeps.attributes"] if e.startswith("sweeps")}
