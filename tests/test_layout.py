"""The package's structure: the numerical core knows nothing of Drake, and no module
imports itself back through others (DESIGN.md section 5). Read from the source text
(``ast``), lazy imports inside functions included."""
import ast
from pathlib import Path

import catheter_drake

PKG = Path(catheter_drake.__file__).resolve().parent
CORE = ("fem", "geometry", "control")


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Absolute names of the catheter_drake modules that ``path`` imports."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def _graph():
    files = {_module_name(p): p for p in PKG.rglob("*.py")}
    return {m: {i for i in _imports(p) if i in files and i != m} for m, p in files.items()}, files


def test_no_import_cycles():
    graph, _ = _graph()
    state, cycles = {}, []

    def visit(m, stack):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if n.startswith(m + "."):      # a package importing its own submodule
                continue
            if state.get(n) == 1:
                cycles.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n, stack)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    assert cycles == [], "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_numerical_core_knows_nothing_of_drake():
    _, files = _graph()
    offenders = []
    for m, p in files.items():
        if m.split(".")[1:2] and m.split(".")[1] in CORE:
            names = _imports(p)
            offenders += [f"{m} imports {i}" for i in names if i.split(".")[0] == "pydrake"
                          or i.startswith("catheter_drake.systems")]
    assert offenders == []


def test_core_folders_hold_their_passes():
    # where a reader looks for each part of the core (DESIGN.md section 5)
    expected = {"fem": {"beam", "cables", "contacts", "banded", "constraint_space", "model", "so3"},
                "geometry": {"centreline", "environment"},
                "control": {"lcp", "mode_qp", "fem_controller", "projection", "robot_controller", "fe_loop"}}
    for folder, modules in expected.items():
        have = {p.stem for p in (PKG / folder).glob("*.py")}
        assert modules <= have, f"{folder}/ lacks {sorted(modules - have)}"
