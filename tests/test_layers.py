"""The package's layering, read from its source: no module imports from a layer above it, there is no
import cycle, and only the top layers read the task config. The layer order is the one docs/DESIGN.md
states; a module missing from ``LAYERS`` fails the test, so a new module must be placed.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = SRC / "fte"

# Bottom to top; a module may import its own layer and the layers below. A prefix covers a package.
LAYERS: list[tuple[str, ...]] = [
    ("fte.errors", "fte.rotations", "fte.progress", "fte.options", "fte.sh", "fte.extras", "fte.jitcache"),  # base
    ("fte.demo", "fte.gaussians"),                                             # plain data
    ("fte.io",),                                                               # files
    ("fte.scene",),                                                            # geometry, density, rendering
    ("fte.motion", "fte.robot", "fte.robots", "fte.sim"),                      # DMPs, perturbations, avoidance, the arm, the physics twin
    ("fte.metrics",),                                                          # measuring
    ("fte.baselines",),                                                        # the compared methods
    ("fte.plan", "fte.methods", "fte.evaluate", "fte.plots", "fte.joint_space", "fte.outcomes"),  # plan, methods, robot and task stages
    ("fte.config",),                                                           # the task config
    ("fte.task", "fte.examples"),                                              # what reads the config
    ("fte.pipeline", "fte.bench", "fte.report", "fte.runs"),                   # the jobs, report, runs at scale
    ("fte.env",),                                                              # closed-loop environments, policy-eval
    ("fte.cli", "fte"),                                                        # the command, the lazy root
]
# Only these read the task config (import fte.config).
CONFIG_READERS = ("fte.config", "fte.task", "fte.examples", "fte.pipeline", "fte.bench", "fte.env", "fte.cli")


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in PKG.rglob("*.py")}


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """Modules of the package that ``name`` imports anywhere in its source (local imports included)."""
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                stem = base[: len(base) - (node.level - 1)]
                mod = ".".join(stem + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not mod.startswith("fte"):
                continue
            for a in node.names:
                sub = f"{mod}.{a.name}"
                out.add(sub if sub in known else mod)
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("fte")}
    # importlib.import_module("fte.x") in the lazy package roots
    out |= {n for n in known if f'"{n}"' in path.read_text() and "import_module" in path.read_text()}
    return {m for m in out if m in known and m != name}


def _layer(name: str) -> int:
    best, best_len = None, -1
    for i, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if (name == p or name.startswith(p + ".")) and len(p) > best_len:
                best, best_len = i, len(p)
    if best is None:
        pytest.fail(f"{name} is in no layer; add it to LAYERS (and to docs/DESIGN.md)")
    return best


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    mods = _modules()
    return {n: _imports(n, p, set(mods)) for n, p in mods.items()}


def test_no_upward_imports(graph):
    bad = []
    for mod, deps in graph.items():
        if mod in ("fte", "fte.scene"):  # lazy roots: they only name their submodules
            continue
        for d in deps:
            if _layer(d) > _layer(mod):
                bad.append(f"{mod} (layer {_layer(mod)}) imports {d} (layer {_layer(d)})")
    assert not bad, "upward imports:\n" + "\n".join(sorted(bad))


def test_no_import_cycles(graph):
    # Tarjan's strongly connected components; any component of more than one module is a cycle.
    index, low, stack, on, comps = {}, {}, [], set(), []
    counter = [0]
    sys.setrecursionlimit(10000)

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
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
            comps.append(comp)

    for v in graph:
        if v not in index:
            visit(v)
    cycles = [sorted(c) for c in comps if len(c) > 1]
    assert not cycles, f"import cycles: {cycles}"


def test_only_the_top_layers_read_the_task_config(graph):
    readers = sorted(m for m, deps in graph.items() if "fte.config" in deps and m != "fte")
    stray = [m for m in readers if not any(m == p or m.startswith(p + ".") for p in CONFIG_READERS)]
    assert not stray, f"modules below the task layer import fte.config: {stray}"
    assert "fte.task.plan" in readers  # the check sees local and relative imports


def test_the_check_catches_an_upward_import(tmp_path):
    # The parser must see a relative, function-local import of a higher layer.
    p = tmp_path / "fte" / "motion" / "x.py"
    p.parent.mkdir(parents=True)
    p.write_text("def f():\n    from ..config import TaskConfig\n")
    deps = _imports("fte.motion.x", p, {"fte.config", "fte.motion.x"})
    assert deps == {"fte.config"} and _layer("fte.config") > _layer("fte.motion.x")


def test_help_imports_nothing_heavy():
    code = ("import sys\nfrom fte.cli import build_parser\ntry:\n    build_parser().parse_args(['synth', '--help'])\n"
            "except SystemExit:\n    pass\nprint(sorted({m.split('.')[0] for m in sys.modules} & "
            "{'numba', 'scipy', 'h5py', 'matplotlib', 'zarr', 'pyarrow', 'av', 'ompl'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"PYTHONPATH": str(SRC), "PATH": "/usr/bin:/bin"})
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_import_fte_leaves_the_environment_alone():
    code = "import os\nbefore = dict(os.environ)\nimport fte\nfte.Demo\nprint(dict(os.environ) == before)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"PYTHONPATH": str(SRC), "PATH": "/usr/bin:/bin"})
    assert out.stdout.strip() == "True"
