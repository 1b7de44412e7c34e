"""The folder layout is the architecture: every import in `reil/` points down the layers, and no
two modules import each other.

The layers, lowest first, are `LAYERS` below. Modules of one layer may import each other (the
lowest layer's five folders are one layer: none of them knows of the loop or a supervisor).

What counts as an import: every `import` / `from ... import` statement anywhere in a module - at
the top, inside a function, under `if TYPE_CHECKING:` - and `importlib.import_module("reil....")`
with a literal name. A function-level import defers the cost, not the dependency, so it counts
the same, with no exemption: a module low down that must name something above it does so by a
string entry point resolved when used (`"reil.envs.cartpole:ContinuousCartPoleEnv"`, as the
Gymnasium registrations in `reil/envs/__init__.py` do), or has the layers above register into it.
`import reil` itself is not an edge: Python runs `reil/__init__.py` for every `reil.*` import,
whatever the importer writes.

`reil/errors.py` is at the bottom: any module may raise a `UserError`. `reil/tasks.py`, the task
registry, is not: its built-in tasks build their supervisors (`reil.supervisors.cartpole`,
`.nav`) and `register_task` checks a task's family against `reil.algorithms.config`, so it sits
just above the supervisors, and everything that runs a task (the loop and up) looks tasks up.
Nothing below the loop needs a task.

The test reads the source with `ast` and imports nothing, so it is quick and cannot be fooled by
import order.
"""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "reil"

# Lowest first. A module belongs to the entry naming it or a package above it (the longest such
# name); "reil" itself (reil/__init__.py) is matched exactly, as the package's front door.
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("errors", ("reil.errors",)),
    ("data, models, envs, metrics, algorithms",
     ("reil.data", "reil.models", "reil.envs", "reil.metrics", "reil.algorithms")),
    ("supervisors", ("reil.supervisors",)),
    ("tasks", ("reil.tasks",)),
    ("interaction", ("reil.interaction",)),
    ("experts", ("reil.experts",)),
    ("protocols", ("reil.protocols",)),
    ("teleop, bench, robots", ("reil.teleop", "reil.bench", "reil.robots")),
    ("api", ("reil", "reil.api")),
    ("cli", ("reil.cli", "reil.__main__")),
]

# Upward imports tolerated while a move is under way: (importer, imported), each with its reason.
# The test fails on an entry that no longer occurs, so this list can only shrink.
ALLOWED: set[tuple[str, str]] = set()  # (importer, imported) pairs tolerated for now, each with its reason


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def layer_of(module: str) -> int | None:
    best, rank = -1, None
    for i, (_, names) in enumerate(LAYERS):
        for name in names:
            hit = module == name if name == "reil" else module == name or module.startswith(name + ".")
            if hit and len(name) > best:
                best, rank = len(name), i
    return rank


def _resolve(name: str) -> str:
    """The module a dotted import name lands in: itself, or the longest enclosing module."""
    while name not in MODULES and "." in name:
        name = name.rsplit(".", 1)[0]
    return name


def imports_of(module: str) -> list[tuple[int, str]]:
    """(line, imported module) for every import of a `reil` module in `module`'s source."""
    path = MODULES[module]
    return imports_in(path.read_text(), module, path.name == "__init__.py")


def imports_in(source: str, module: str, is_package: bool = False) -> list[tuple[int, str]]:
    package = module if is_package else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(source)):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(up + ([base] if base else []))
            # `from reil.cli import train` imports the module reil.cli.train
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == "import_module" and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            targets = [node.args[0].value]
        for t in dict.fromkeys(_resolve(t) for t in targets if t.startswith("reil.")):
            if t not in ("reil", module):
                out.append((node.lineno, t))
    return out


def _where(module: str, line: int) -> str:
    return f"{MODULES[module].relative_to(PACKAGE.parent)}:{line}"


def test_the_walk_sees_every_kind_of_import():
    source = """
import reil
import reil.data.buffer
from reil.cli import main
from ..cli.common import parse_overrides
from . import flags

def handler():
    from reil.interaction.loop import run_episode
    import importlib
    return importlib.import_module("reil.bench.throughput")

class Lazy:
    def method(self):
        if True:
            from reil.supervisors import cartpole
"""
    found = [t for _, t in imports_in(source, "reil.algorithms.reil")]
    assert found == ["reil.data.buffer", "reil.cli.main", "reil.cli.common", "reil.algorithms.flags",
                     "reil.interaction.loop", "reil.bench.throughput", "reil.supervisors.cartpole"]


def test_every_module_has_a_layer():
    missing = sorted(m for m in MODULES if layer_of(m) is None)
    assert not missing, ("modules in no layer; place each in LAYERS of tests/test_layers.py (the layout is "
                         "the architecture):\n  " + "\n  ".join(missing))


def test_imports_point_down_the_layers():
    upward, allowed = [], set()
    for src in MODULES:
        for line, dst in imports_of(src):
            ls, ld = layer_of(src), layer_of(dst)
            if ls is None or ld is None or ld <= ls:
                continue
            if (src, dst) in ALLOWED:
                allowed.add((src, dst))
                continue
            upward.append(f"{_where(src, line)}: {src} ({LAYERS[ls][0]}) imports {dst} ({LAYERS[ld][0]})")
    assert not upward, "imports from a lower layer to a higher one:\n  " + "\n  ".join(upward)
    assert allowed == ALLOWED, f"ALLOWED entries that no longer occur; delete them: {sorted(ALLOWED - allowed)}"


def test_no_two_modules_import_each_other():
    edges: dict[str, dict[str, int]] = {}
    for src in MODULES:
        for line, dst in imports_of(src):
            edges.setdefault(src, {}).setdefault(dst, line)
    cycles = [f"{a} ({_where(a, edges[a][b])}) <-> {b} ({_where(b, edges[b][a])})"
              for a in sorted(edges) for b in sorted(edges[a]) if a < b and a in edges.get(b, {})]
    assert not cycles, "modules that import each other:\n  " + "\n  ".join(cycles)
