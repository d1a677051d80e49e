"""The import rule, read from the source: stages depend one way (collect <- datasets <- train <- evaluate)
and no modules import each other in a loop. Every import counts, at the top of a module or inside a
function, except those under `if TYPE_CHECKING:` (annotations only, never run)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("collect", "datasets", "train", "evaluate")


def modules() -> dict[str, Path]:
    out = {}
    for stage in STAGES:
        for f in sorted((ROOT / stage).rglob("*.py")):
            parts = f.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def _runtime_nodes(tree: ast.AST):
    """Every node except the bodies of `if TYPE_CHECKING:` blocks."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and ast.unparse(child.test) in ("TYPE_CHECKING", "typing.TYPE_CHECKING"):
                stack.extend(child.orelse)
                continue
            stack.append(child)


def imports_of(path: Path, known: dict[str, Path]) -> set[str]:
    """The foldcell modules `path` imports: a `from a import b` names a.b when b is a module, and a
    when b is a name defined in a (a package's own `__init__`, which Python runs first for any of its
    submodules, is counted only where one of its names is used)."""
    found = set()
    for node in _runtime_nodes(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [
                f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in known else node.module for a in node.names
            ]
        else:
            continue
        found |= {n for n in names if n in known}
    return found


def graph() -> dict[str, set[str]]:
    known = modules()
    return {m: imports_of(f, known) - {m} for m, f in known.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g.get(v, ())):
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

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_no_stage_imports_a_later_stage():
    g = graph()
    rank = {s: i for i, s in enumerate(STAGES)}
    upward = sorted(
        f"{m} imports {n}" for m, deps in g.items() for n in deps if rank[n.split(".")[0]] > rank[m.split(".")[0]]
    )
    assert upward == [], "a lower stage imports a higher one (conf/ wires them instead): " + "; ".join(upward)


def test_no_modules_import_each_other_in_a_loop():
    loops = cycles(graph())
    assert loops == [], "import loops: " + "; ".join(" <-> ".join(c) for c in loops)


def test_the_checks_see_a_loop_and_skip_only_type_checking_imports(tmp_path):
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    path = tmp_path / "probe.py"
    path.write_text(
        "import datasets.schema\nfrom typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from evaluate import report\n"
        "def f():\n    from train import models\n"
    )
    known = {"datasets.schema": path, "evaluate.reporting.report": path, "train.models": path}
    assert imports_of(path, known) == {
        "datasets.schema",
        "train.models",
    }  # in-function imports count; TYPE_CHECKING ones do not
