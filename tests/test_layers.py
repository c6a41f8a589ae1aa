"""The package's import rules, read from the source (ast), not from a running import:
every import goes down the wings (docs/architecture.md) and no modules import each other
in a circle; `verify` never imports uavjax, JAX or Hydra."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Lower rank = lower floor; a module may import its own rank or below, never above.
RANKS = {
    "verify": 0,
    "uavjax._lazy": 1,
    "uavjax.records": 1,
    "uavjax.conf": 1,  # the shipped configuration (conf/ in the source tree): data only
    "uavjax.sim": 2,
    "uavjax.plan": 3,
    "uavjax.grids": 4,
    "uavjax.studies": 5,
    "uavjax.app": 6,
    "uavjax.bench": 7,
    "uavjax": 8,  # the facade (__init__, __main__) sits on top of everything
}
FORBIDDEN = {"verify": ("jax", "optax", "hydra", "omegaconf", "uavjax")}


def modules(root: Path, packages=("uavjax", "verify")) -> dict[str, Path]:
    """Dotted module name -> file, for every .py of the packages (a package is its __init__)."""
    out = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def imports(name: str, path: Path, known: dict) -> set[str]:
    """Every module `name` imports, at any depth of its code (function bodies and
    TYPE_CHECKING blocks too), resolved to the modules in `known` or left as written."""
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            for alias in node.names:  # `from pkg import module` imports the module
                sub = f"{target}.{alias.name}"
                found.add(sub if sub in known else target)
    return found


def rank(module: str):
    """The floor of a module of ours (the longest matching prefix), None for outside code."""
    best = None
    for prefix, r in RANKS.items():
        if (module == prefix or module.startswith(prefix + ".")) and (best is None or len(prefix) > len(best[0])):
            best = (prefix, r)
    return None if best is None else best[1]


def problems(root: Path) -> list[str]:
    """Each broken rule, as a sentence naming the modules."""
    known = modules(root)
    graph = {name: imports(name, path, known) for name, path in known.items()}
    out = []
    for name, targets in graph.items():
        top = name.split(".")[0]
        for target in sorted(targets):
            if any(target == f or target.startswith(f + ".") for f in FORBIDDEN.get(top, ())):
                out.append(f"{name} imports {target}, which {top} must never import")
            elif rank(target) is not None and name not in ("uavjax", "uavjax.__main__") and rank(target) > rank(name):
                out.append(f"{name} imports {target}, a higher wing")
    # circles: a depth-first search over our own modules
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(t for t in graph[node] if t in graph and t != node):
            if state.get(nxt) == "open":
                out.append("import circle: " + " -> ".join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node)
    return out


def test_imports_go_down_and_never_in_a_circle():
    assert problems(ROOT) == []


def test_every_module_has_a_wing():
    assert [name for name in modules(ROOT) if rank(name) is None] == []


def _write(root: Path, files: dict) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


@pytest.mark.parametrize("files, expected", [
    ({"uavjax/sim/a.py": "from ..plan import b\n", "uavjax/plan/b.py": ""}, "uavjax.sim.a imports uavjax.plan.b, a higher wing"),
    ({"uavjax/sim/a.py": "def f():\n    from uavjax.app.cli import main\n", "uavjax/app/cli.py": ""},
     "uavjax.sim.a imports uavjax.app.cli, a higher wing"),
    ({"uavjax/plan/a.py": "from . import b\n", "uavjax/plan/b.py": "from typing import TYPE_CHECKING\n"
      "if TYPE_CHECKING:\n    from .a import X\n"}, "import circle: uavjax.plan.a -> uavjax.plan.b -> uavjax.plan.a"),
    ({"verify/x.py": "import jax\n"}, "verify.x imports jax, which verify must never import"),
    ({"uavjax/plan/a.py": "import uavjax\n"}, "uavjax.plan.a imports uavjax, a higher wing"),
])
def test_the_checker_finds_each_kind_of_break(tmp_path, files, expected):
    _write(tmp_path, {"uavjax/__init__.py": "", "verify/__init__.py": "", **files})
    assert expected in problems(tmp_path)


def test_every_experiment_names_a_registered_study_and_every_planner_runs():
    from uavjax.plan.pipeline import PLANNERS
    from uavjax.sim.setup import PLANNER_NAMES
    from uavjax.studies.registry import STUDIES

    named = {line.split(":", 1)[1].strip() for path in (ROOT / "conf" / "experiment").glob("*.yaml")
             for line in path.read_text().splitlines() if line.startswith("study:")}
    assert named == set(STUDIES)
    assert set(PLANNERS) == set(PLANNER_NAMES)
