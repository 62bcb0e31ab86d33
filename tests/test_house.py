"""The house rules, read from the source: imports run down the layers only, the nodes meet only
over keys, no module over 400 lines, no function over 80.

Every import counts, including those inside functions and under TYPE_CHECKING: a lazy import is
still a dependency, only a cheaper one.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "hilmesh"

LAYERS: list[set[str]] = [
    {"errors", "similitude", "configfile"},
    {"components", "vehicle"},
    {"plants"},
    {"realtime"},
    {"mesh"},
    {"rig"},
    {"mesh.security", "display"},
    {"stations", "coordinator", "simhost", "record", "view"},
    {"emulators"},
    {"compose", "launch"},
    {"characterize", "scenario"},
    {"demo", "report"},
    {"testing"},
    {"cli", "__main__"},
]
"""From the bottom up: a module may import its own layer's packages and those below."""
PEERS = {"stations", "coordinator", "simhost", "record", "view"}
"""The nodes: they meet over keys, never by importing each other."""
MESH_SECURITY_BELOW_RIG = {"mesh.security.client", "mesh.security.refusal"}
"""What a session opens with: a client's credentials and the diagnosis of a refusal."""
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 80


def _unit(module: str) -> str:
    """The layer unit of a dotted module under hilmesh: `mesh.security` or the first part."""
    parts = module.split(".")
    if parts[:2] == ["mesh", "security"] and module not in MESH_SECURITY_BELOW_RIG:
        return "mesh.security"
    return parts[0]


def _layer(unit: str) -> int:
    for i, layer in enumerate(LAYERS):
        if unit in layer:
            return i
    raise AssertionError(f"package {unit!r} has no layer in tests/test_house.py")


def _modules() -> list[tuple[str, Path]]:
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).with_suffix("")
        parts = [p for p in rel.parts if p != "__init__"]
        out.append((".".join(parts), path))
    return out


def _imports(path: Path) -> set[str]:
    """The hilmesh modules a file imports, dotted below `hilmesh.`."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "hilmesh":
                found.update(a.name for a in node.names)
            elif node.module.startswith("hilmesh."):
                found.add(node.module.removeprefix("hilmesh."))
        elif isinstance(node, ast.Import):
            found.update(
                a.name.removeprefix("hilmesh.") for a in node.names if a.name.startswith("hilmesh.")
            )
    return found


def test_every_import_runs_down_the_layers_and_the_nodes_do_not_import_each_other() -> None:
    wrong = []
    for module, path in _modules():
        if module in ("", "__main__") or ("." not in module and module == "__init__"):
            continue
        unit = _unit(module) if module else ""
        if not unit:
            continue
        own = _layer(unit)
        for imported in sorted(_imports(path)):
            other = _unit(imported)
            if other in ("", unit) or imported == "__version__":
                continue
            if _layer(other) > own:
                wrong.append(f"{module} imports {imported} (a higher layer)")
            elif unit in PEERS and other in PEERS:
                wrong.append(f"{module} imports {imported} (nodes meet over keys)")
    assert not wrong, "\n".join(wrong)


def test_no_module_is_over_400_lines() -> None:
    long = [
        f"{path.relative_to(PACKAGE.parent)}: {n} lines"
        for _, path in _modules()
        if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES
    ]
    assert not long, "\n".join(long)


def test_no_function_is_over_80_lines() -> None:
    long = []
    for _, path in _modules():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno} {node.name} {n}")
    assert not long, "\n".join(long)


def test_the_rules_can_fail() -> None:
    """The import reader sees lazy and TYPE_CHECKING imports, so the layer test is not vacuous."""
    here = _imports(Path(__file__))
    assert here == set(), here
    sample = PACKAGE / "cli" / "__init__.py"
    assert _imports(sample), "the CLI imports hilmesh modules"
    assert _layer("cli") > _layer("mesh") and _layer("mesh.security") > _layer("rig")
