"""What a wheel carries: the shipped policies and scenarios must be package data, or a
non-editable install silently benchmarks without them."""

from __future__ import annotations

import fnmatch
import sys
from pathlib import Path

import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]


def _package_data() -> dict[str, list[str]]:
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return doc["tool"]["setuptools"]["package-data"]


def test_every_shipped_policy_file_is_package_data():
    patterns = _package_data()["baselines"]
    files = [
        p.relative_to(ROOT / "baselines").as_posix()
        for p in (ROOT / "baselines" / "policies").rglob("*")
        if p.is_file()
    ]
    assert any(f.endswith("model.zip") for f in files)
    missing = [f for f in files if not any(fnmatch.fnmatch(f, pat) for pat in patterns)]
    assert not missing, f"not in [tool.setuptools.package-data] baselines: {missing}"


def test_every_benchmarl_task_config_is_package_data():
    """The BenchMARL task YAMLs (baselines/benchmarl_conf) ship in the wheel."""
    patterns = _package_data()["baselines"]
    conf = ROOT / "baselines" / "benchmarl_conf"
    files = [p.relative_to(ROOT / "baselines").as_posix() for p in conf.rglob("*.yaml")]
    assert "benchmarl_conf/task/auv/paper.yaml" in files
    missing = [f for f in files if not any(fnmatch.fnmatch(f, pat) for pat in patterns)]
    assert not missing, f"not in [tool.setuptools.package-data] baselines: {missing}"


def test_every_builtin_scenario_is_package_data():
    patterns = _package_data()["auv_formation_env"]
    pkg = ROOT / "auv_formation_env"
    files = [p.relative_to(pkg).as_posix() for p in (pkg / "scenarios").glob("*") if p.is_file()]
    assert "scenarios/paper.toml" in files
    assert all(any(fnmatch.fnmatch(f, pat) for pat in patterns) for f in files)


def _fresh(code: str) -> str:
    import subprocess

    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True
    )
    return out.stdout.strip()


@pytest.mark.long
def test_the_simulation_modules_do_not_import_gymnasium():
    """The physics and the core (issue 17): no gymnasium, pettingzoo or matplotlib on import;
    the Gymnasium ids are still registered once gymnasium is imported, in either order."""
    got = _fresh(
        "import sys\n"
        "import auv_formation_env.dynamics, auv_formation_env.core, auv_formation_env.env_core\n"
        "print(sorted(m for m in ('gymnasium', 'pettingzoo', 'matplotlib') if m in sys.modules))"
    )
    assert got == "[]"
    for code in (
        "import auv_formation_env\nimport gymnasium as gym\n",
        "import gymnasium as gym\nimport auv_formation_env\n",
        "import auv_formation_env\nimport gymnasium.spaces\nimport gymnasium as gym\n",
    ):
        got = _fresh(
            code + "from auv_formation_env.registration import IDS\n"
            "print(all(i in gym.registry for i in IDS))"
        )
        assert got == "True", code


def test_randomize_spec_is_importable_from_the_top_level():
    import auv_formation_env as afe
    from auv_formation_env.env_core import RandomizeSpec

    assert afe.RandomizeSpec is RandomizeSpec
    from auv_formation_env import RandomizeSpec as again  # noqa: F401 - the form users write

    assert again is RandomizeSpec


#: The folders whose modules the import graph covers: the two packages, and the benchmark
#: scripts (not a package: they import each other by bare name, ``from toolchain import Busy``).
GRAPH_ROOTS = ("auv_formation_env", "baselines", "benchmarks")


def _import_graph(roots: tuple[str, ...] = GRAPH_ROOTS) -> dict[str, set[str]]:
    """Module (``root.name``) -> the modules of ``roots`` it imports (any import statement:
    module level, function level or under TYPE_CHECKING), from the sources. Importing a
    package itself (``import auv_formation_env``) is no edge; ``importlib`` calls are not
    seen."""
    import ast

    mods = {f"{r}.{f.stem}" for r in roots for f in (ROOT / r).glob("*.py")}
    graph: dict[str, set[str]] = {}
    for r in roots:
        for f in (ROOT / r).glob("*.py"):
            deps: set[str] = set()
            for node in ast.walk(ast.parse(f.read_text())):
                if isinstance(node, ast.ImportFrom):
                    if node.level == 1:  # relative, within the package
                        if node.module:
                            deps.add(f"{r}.{node.module.split('.')[0]}")
                        else:
                            deps |= {f"{r}.{a.name}" for a in node.names}
                    elif node.module:
                        parts = node.module.split(".")
                        if len(parts) > 1:
                            deps.add(".".join(parts[:2]))
                        else:
                            deps |= {f"{parts[0]}.{a.name}" for a in node.names}
                            deps.add(f"{r}.{parts[0]}")  # a script's sibling, by bare name
                elif isinstance(node, ast.Import):
                    for a in node.names:
                        parts = a.name.split(".")
                        deps.add(".".join(parts[:2]) if len(parts) > 1 else f"{r}.{parts[0]}")
            me = f"{r}.{f.stem}"
            graph[me] = {d for d in deps if d in mods and d != me}
    return graph


def _circle(graph: dict[str, set[str]], start: str) -> list[str] | None:
    """An import path from ``start`` back to itself (None if there is none)."""
    todo, seen = [(m, [start, m]) for m in sorted(graph[start])], set()
    while todo:
        m, path = todo.pop()
        if m == start:
            return path
        if m not in seen:
            seen.add(m)
            todo.extend((d, [*path, d]) for d in sorted(graph[m]))
    return None


def test_the_import_graph_sees_every_kind_of_import():
    """The graph holds module-level, function-level, relative and sibling-script imports, so
    the circle test below is not vacuous."""
    graph = _import_graph()
    assert "auv_formation_env.env_core" in graph["baselines.scoring"]  # module level
    assert "baselines.scoring" in graph["baselines.ray_backend"]  # from . import scoring
    assert "baselines.rllib_ppo" in graph["baselines.policy_io"]  # function level
    assert "baselines.train" in graph["baselines.digest"]  # function level, relative
    assert "benchmarks.toolchain" in graph["benchmarks.engine"]  # a sibling script
    assert "baselines.benchmark" in graph["benchmarks.stability"]  # from baselines import ...


def test_the_project_has_no_import_circle():
    """No module of auv_formation_env, baselines or benchmarks/ reaches itself through the
    project's imports, function-level ones included (issue 26): the physics phases do not
    import the metrics, the metrics do not import the core, evaluate's command line and
    the Ray backend do not import each other; and imports flow one way: the library never
    imports the baselines (the console script reaches them by importlib only), neither
    imports the benchmark scripts."""
    graph = _import_graph()
    for start in graph:
        path = _circle(graph, start)
        assert path is None, "import circle: " + " -> ".join(path)
    assert "auv_formation_env.metrics" not in graph["auv_formation_env.communication"]
    assert "auv_formation_env.core" not in graph["auv_formation_env.metrics"]
    for mod, deps in graph.items():
        root = mod.split(".")[0]
        wrong = {d for d in deps if GRAPH_ROOTS.index(d.split(".")[0]) > GRAPH_ROOTS.index(root)}
        assert not wrong, f"{mod} imports {sorted(wrong)}, which sit above it"
