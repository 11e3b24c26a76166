"""The import graph of the ``jaxdem`` package from its source (AST), its cycles, and the
imports made inside functions.

    python benchmarks/import_cycles.py            # engine modules (jaxdem.lab and jaxdem.cli left out)
    python benchmarks/import_cycles.py --all      # every module of jaxdem

Edges are the module-level imports (``if TYPE_CHECKING:`` blocks left out: they never run);
importing ``a.b.c`` also imports the packages ``a.b`` above it (not counted from inside them).
Exit status 1 if there is a cycle. Imports inside functions are listed with their line
(they do not enter the graph: they run after every module has loaded).
"""
from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "jaxdem"


def modules() -> dict[str, Path]:
    out = {}
    for f in sorted(PKG.rglob("*.py")):
        parts = list(f.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _targets(node, mod: str, is_pkg: bool, known) -> list[str]:
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = node.module or ""
    if node.level:
        pkg = mod.split(".") if is_pkg else mod.split(".")[:-1]
        pkg = pkg[: len(pkg) - (node.level - 1)]
        base = ".".join(pkg + ([base] if base else []))
    out = [base]
    out += [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in known]
    return out


def graph(mods: dict[str, Path]):
    edges: dict[str, set[str]] = {m: set() for m in mods}
    inner: list[tuple[str, int, str]] = []
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(), str(path))
        is_pkg = path.name == "__init__.py"

        def visit(body, top: bool):
            for node in body:
                if isinstance(node, ast.If) and _is_type_checking(node):
                    continue
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    for t in _targets(node, mod, is_pkg, mods):
                        if not t.startswith("jaxdem"):
                            if not top:
                                inner.append((mod, node.lineno, t))
                            continue
                        if not top:
                            inner.append((mod, node.lineno, t))
                            continue
                        # the target and the packages above it (not the importer's own)
                        parts = t.split(".")
                        for k in range(1, len(parts) + 1):
                            q = ".".join(parts[:k])
                            if q in mods and q != mod and not mod.startswith(q + ".") and q != "jaxdem":
                                edges[mod].add(q)
                        if t == "jaxdem" and mod != "jaxdem":
                            edges[mod].add("jaxdem")
                for child_body in _bodies(node):
                    visit(child_body, top and not isinstance(
                        node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

        visit(tree.body, True)
    return edges, inner


def _bodies(node):
    for name in ("body", "orelse", "finalbody", "handlers"):
        b = getattr(node, name, None)
        if isinstance(b, list) and b and isinstance(b[0], ast.AST):
            yield b


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                strong(w)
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

    for v in sorted(edges):
        if v not in index:
            strong(v)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--all", action="store_true", help="include jaxdem.lab and jaxdem.cli")
    a = ap.parse_args(argv)
    mods = modules()
    if not a.all:
        mods = {m: p for m, p in mods.items() if not (m.startswith("jaxdem.lab") or m == "jaxdem.cli"
                                                     or m == "jaxdem.__main__")}
    edges, inner = graph(mods)
    edges = {m: {t for t in ts if t in mods} for m, ts in edges.items()}
    found = cycles(edges)
    print(f"{len(mods)} modules, {sum(map(len, edges.values()))} import edges")
    for c in found:
        print("CYCLE:", " <-> ".join(c))
    for mod, line, t in inner:
        print(f"import inside a function: {mod}:{line} {t}")
    # The same graph with the imports inside functions: a cycle here is one they hide.
    full = {m: set(ts) for m, ts in edges.items()}
    for mod, _, t in inner:
        if t in mods and t != mod and t != "jaxdem":
            full[mod].add(t)
    hidden = [c for c in cycles(full) if c not in found]
    for c in hidden:
        print("CYCLE hidden by imports inside functions:", " <-> ".join(c))
    print("no cycle" if not found else f"{len(found)} cycle(s)",
          "(none hidden)" if not hidden else f"({len(hidden)} hidden)")
    return 1 if found or hidden else 0


if __name__ == "__main__":
    sys.exit(main())
