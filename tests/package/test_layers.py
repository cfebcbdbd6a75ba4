"""The package's floors: every import (function-local ones included) runs down the floors, none forms a cycle,
and printing, flags, progress bars, plots and windows live only in the faces."""

import ast
from pathlib import Path

import jaxrace

PACKAGE = Path(jaxrace.__file__).parent
# floor of each top-level part of the package; a module may import its own floor or a lower one
FLOORS = {"errors": 0, "data": 0, "sim": 0, "io": 1, "learn": 2, "race": 3, "pipeline": 4, "policies": 3,
          "viz": 5, "gym": 5, "gym_vector": 5, "play": 5, "cli": 6, "__main__": 6}
FACE_FLOOR = 5
FACE_ONLY_MODULES = ("argparse", "tqdm", "matplotlib", "pygame", "PIL", "imageio", "tensorboardX")


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path, name: str, is_package: bool) -> set[str]:
    """Every module this file imports, anywhere in it, resolved to absolute names."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.add(module)
            found.update(f"{module}.{alias.name}" for alias in node.names)  # `from pkg import module`
    return found


def graph(root: Path) -> dict[str, set[str]]:
    modules = {module_name(p, root): p for p in root.rglob("*.py")}
    edges = {}
    for name, path in modules.items():
        deps = imports_of(path, name, path.name == "__init__.py")
        edges[name] = {d for d in deps if d in modules and d != name}
    return edges


def floor(name: str, root_name: str):
    parts = name.split(".")
    return 0 if len(parts) == 1 else FLOORS.get(parts[1])


def upward_imports(edges, root_name):
    return sorted((a, b) for a, deps in edges.items() for b in deps
                  if floor(b, root_name) > floor(a, root_name))


def cycles(edges):
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, found, counter = {}, {}, [], set(), [], [0]

    def visit(v):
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
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def test_every_module_has_a_floor():
    edges = graph(PACKAGE)
    assert [m for m in edges if floor(m, "jaxrace") is None] == []


def test_imports_run_down_the_floors_without_cycles():
    edges = graph(PACKAGE)
    assert upward_imports(edges, "jaxrace") == []
    assert cycles(edges) == []


def test_printing_flags_bars_plots_and_windows_only_in_faces():
    offenders = []
    for path in PACKAGE.rglob("*.py"):
        name = module_name(path, PACKAGE)
        if floor(name, "jaxrace") >= FACE_FLOOR:
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print":
                offenders.append(f"{name}:{node.lineno} print")
        for dep in imports_of(path, name, path.name == "__init__.py"):
            if dep.split(".")[0] in FACE_ONLY_MODULES:
                offenders.append(f"{name} imports {dep}")
    assert offenders == []


def test_the_check_catches_a_planted_upward_import_and_cycle(tmp_path):
    """The same checks on a planted package: sim reaching up into cli, and a cycle inside learn."""
    root = tmp_path / "jaxrace"
    for folder in ("sim", "learn", "cli"):
        (root / folder).mkdir(parents=True)
        (root / folder / "__init__.py").write_text("")
    (root / "__init__.py").write_text("")
    (root / "sim" / "env.py").write_text("def f():\n    from jaxrace.cli import args\n")
    (root / "cli" / "args.py").write_text("")
    (root / "learn" / "a.py").write_text("from jaxrace.learn import b\n")
    (root / "learn" / "b.py").write_text("from . import a\n")
    edges = graph(root)
    assert ("jaxrace.sim.env", "jaxrace.cli.args") in upward_imports(edges, "jaxrace")
    assert ["jaxrace.learn.a", "jaxrace.learn.b"] in cycles(edges)
