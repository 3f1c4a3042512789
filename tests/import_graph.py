"""The project's module import graph, read from the source (imports inside functions count).

    python tests/import_graph.py        # prints every import cycle and the layering violations

tests/test_layout.py asserts on the same graph: no cycle, and imports flow
experiments -> sim -> planning only.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("planning", "sim", "experiments")
# Which top-level packages each package may import (DESIGN.md: experiments -> sim -> planning).
ALLOWED = {"planning": {"planning"}, "sim": {"sim", "planning"}, "experiments": {"experiments", "sim", "planning"}}
# The rooms of experiments/ and the rooms each may import: the run machinery at the bottom, the
# pipeline's stages on it, the report and the studies above, the command line and benchmarks on top.
ROOMS = {"run": {"run"}, "pipeline": {"pipeline", "run"}, "report": {"report", "pipeline", "run"},
         "studies": {"studies", "pipeline", "run"},
         "cli": {"cli", "studies", "report", "pipeline", "run"},
         "bench": {"bench", "studies", "report", "pipeline", "run"}}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    """Every module of the three packages: dotted name -> file."""
    return {module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The project module an imported dotted name lands in (a name imported from a module is that module)."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def imports_of(module: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The project modules ``module`` imports anywhere in its file (top level or inside functions)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names = [f"{base}.{a.name}" for a in node.names] + [base]
        else:
            continue
        for n in names:
            target = _resolve(n, modules)
            if target is not None and target != module:
                found.add(target)
    # A package's __init__ is imported by its submodules implicitly; that is not an edge of the code.
    return found


def graph() -> dict[str, set[str]]:
    modules = project_modules()
    return {m: imports_of(m, p, modules) for m, p in modules.items()}


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(out)


def layering_violations(edges: dict[str, set[str]]) -> list[tuple[str, str]]:
    return sorted((a, b) for a, targets in edges.items() for b in targets
                  if b.split(".")[0] not in ALLOWED[a.split(".")[0]])


def room(module: str) -> str | None:
    """The room of an experiments module (experiments.<room>.<module>), None for anything else."""
    parts = module.split(".")
    return parts[1] if parts[0] == "experiments" and len(parts) > 2 else None


def room_violations(edges: dict[str, set[str]]) -> list[tuple[str, str]]:
    return sorted((a, b) for a, targets in edges.items() for b in targets
                  if room(a) and room(b) and room(b) not in ROOMS[room(a)])


def private_imports() -> list[tuple[str, str]]:
    """(module, name) for every underscore name imported from another project module."""
    modules = project_modules()
    out = []
    for m, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and _resolve(node.module, modules):
                out += [(m, f"{node.module}.{a.name}") for a in node.names
                        if a.name.startswith("_") and not a.name.startswith("__")]
    return sorted(out)


def main() -> None:
    edges = graph()
    found = cycles(edges)
    print(f"{len(edges)} modules, {sum(map(len, edges.values()))} import edges")
    print(f"{len(found)} import cycles" + (":" if found else ""))
    for c in found:
        print("  " + " <-> ".join(c))
    bad = layering_violations(edges)
    print(f"{len(bad)} imports against the layering" + (":" if bad else ""))
    for a, b in bad:
        print(f"  {a} -> {b}")
    rooms = room_violations(edges)
    print(f"{len(rooms)} imports against the rooms of experiments/" + (":" if rooms else ""))
    for a, b in rooms:
        print(f"  {a} -> {b}")
    private = private_imports()
    print(f"{len(private)} private names imported across modules" + (":" if private else ""))
    for m, name in private:
        print(f"  {m} imports {name}")


if __name__ == "__main__":
    main()
