"""The package's shape: no import cycles, and the pure parts import no Zenoh and no Rerun."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "uwmap"
# pure: arrays and values in, values out (no transport, no viewer)
PURE = [
    "mission",
    "robot_agent/registration",
    "common/errors.py",
    "common/keys.py",
    "common/wire.py",
    "common/frames.py",
    "common/vertex.py",
    "common/connection.py",
    "common/cli_args.py",
    "link_shaper/shaper.py",
    "link_shaper/token_bucket.py",
    "robot_agent/agent.py",
    "robot_agent/graph.py",
    "robot_agent/strategy.py",
    "robot_agent/codec.py",
    "launch/evaluation.py",
]


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str]) -> set[str]:
    """Modules ``path`` imports anywhere in it (lazy imports in functions included)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            submodules = {f"{node.module}.{alias.name}" for alias in node.names} & modules
            found |= submodules or {node.module}
        elif isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
    return found


def _graph() -> dict[str, set[str]]:
    files = {_module_name(path): path for path in PACKAGE.rglob("*.py")}
    modules = set(files)
    return {name: _imports(path, modules) & modules - {name} for name, path in files.items()}


def test_no_module_imports_itself_through_others() -> None:
    graph = _graph()
    state: dict[str, int] = {}  # 1 on the current path, 2 done
    cycles: list[list[str]] = []

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for imported in sorted(graph[module]):
            if state.get(imported) == 1:
                cycles.append([*path[path.index(imported) :], imported])
            elif imported not in state:
                visit(imported, [*path, imported])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert cycles == [], "\n".join(" -> ".join(cycle) for cycle in cycles)


@pytest.mark.parametrize("part", PURE)
def test_pure_parts_import_no_transport_and_no_viewer(part: str) -> None:
    target = PACKAGE / part
    files = sorted(target.rglob("*.py")) if target.is_dir() else [target]
    assert files, part
    for path in files:
        if path.name.startswith("cmd_"):
            continue  # a command module is the edge, not the pure part
        imported = _imports(path, set())
        heavy = {name for name in imported if name.split(".")[0] in {"zenoh", "rerun"}}
        heavy |= {
            name
            for name in imported
            if name.startswith(("uwmap.viewer", "uwmap.common.session", "uwmap.common.process"))
        }
        assert not heavy, f"{path.relative_to(PACKAGE)} imports {sorted(heavy)}"
