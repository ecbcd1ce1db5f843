"""The package's layers point one way, and its modules import each other without cycles.

Read from the source (every `import` statement, at module level or inside a function, so a
deferred import cannot hide an edge): envs <- vision and the registry <- data <- agents <-
runner <- the entry points, and inside the runner package its modules in their own order (the
package's `__init__` re-exports them all). A new import that points up, or closes a cycle,
fails here."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "synjax"
# The rank of each layer (the first part after `synjax.`); a module imports only its own rank
# or lower ones. The top-level package (`synjax`) is the registry's facade.
RANK = {
    "envs": 0,
    "run_lock": 0,
    "plotting": 0,
    "batching": 0,
    "vision": 1,
    "registry": 1,
    "synjax": 1,
    "data": 2,
    "agents": 3,
    "runner": 4,
    "train": 5,
    "evaluate": 5,
    "gymnasium": 5,
    "teleop": 5,
    "experiment": 5,
}
# Inside a layer that is a package of modules with one purpose each, the same rule among them.
SUB_RANK = {
    "runner": {
        "results": 0,
        "devices": 0,
        "lanes": 0,
        "run_dir": 0,
        "checkpoints": 1,
        "safety": 1,
        "progress": 1,
        "report": 1,
        "policies": 1,
        "loggers": 1,
        "loop": 2,
        "": 3,  # synjax.runner itself: the facade
    },
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str]) -> set[str]:
    """The synjax modules `path` imports (`from a.b import c` counts `a.b.c` when that is a
    module, else `a.b`)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "synjax"}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module.split(".")[0] != "synjax":
                continue
            subs = {f"{node.module}.{a.name}" for a in node.names} & modules
            out |= subs or {node.module}
    return out


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    return {m: _imports(p, set(files)) - {m} for m, p in files.items()}


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "synjax"


def test_every_layer_is_ranked():
    assert {_layer(m) for m in _graph()} <= set(RANK), "a new top-level module: give it a rank"


def test_layers_point_one_way():
    up = sorted(
        f"{m} -> {n}"
        for m, deps in _graph().items()
        for n in deps
        if RANK[_layer(n)] > RANK[_layer(m)]
    )
    assert not up, "imports that point up a layer:\n" + "\n".join(up)


def _sub(module: str) -> tuple[str, str] | None:
    """`(layer, module within it)` for a module of a layer in `SUB_RANK`; else None."""
    parts = module.split(".")
    if len(parts) < 2 or parts[1] not in SUB_RANK:
        return None
    return parts[1], ".".join(parts[2:])


def test_every_module_of_a_ranked_package_is_ranked():
    missing = sorted(m for m in _graph() if (s := _sub(m)) and s[1] not in SUB_RANK[s[0]])
    assert not missing, "new modules in a ranked package: give them a rank in SUB_RANK"


def test_modules_inside_a_package_point_one_way():
    up = sorted(
        f"{m} -> {n}"
        for m, deps in _graph().items()
        for n in deps
        if (a := _sub(m))
        and (b := _sub(n))
        and a[0] == b[0]
        and SUB_RANK[b[0]][b[1]] > SUB_RANK[a[0]][a[1]]
    )
    assert not up, "imports that point up inside a package:\n" + "\n".join(up)


def test_no_import_cycles():
    graph = _graph()
    cycles, state = [], {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = "open"
        for n in sorted(graph.get(m, ())):
            if state.get(n) == "open":
                cycles.append(" -> ".join(path[path.index(n) :] + [n]))
            elif n not in state:
                visit(n, path + [n])
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_the_check_sees_a_deferred_upward_import(tmp_path):
    bad = tmp_path / "mod.py"
    bad.write_text("def f():\n    from synjax.agents import bc\n    import synjax.runner\n")
    assert _imports(bad, {"synjax.agents.bc"}) == {"synjax.agents.bc", "synjax.runner"}
