"""What a wheel carries: the shipped policies and scenarios must be package data, or a
non-editable install silently benchmarks without them."""

from __future__ import annotations

import fnmatch
import sys
from pathlib import Path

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


def _import_graph(pkg: str) -> dict[str, set[str]]:
    """Module -> the package's modules it imports (any import statement: module level,
    function level or under TYPE_CHECKING), from the sources."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / pkg
    mods = {f.stem for f in root.glob("*.py")}
    graph: dict[str, set[str]] = {}
    for f in root.glob("*.py"):
        deps: set[str] = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level == 1:
                    deps |= (
                        {node.module.split(".")[0]} if node.module else {a.name for a in node.names}
                    )
                elif node.module and node.module.split(".")[0] == pkg:
                    parts = node.module.split(".")
                    deps |= {parts[1]} if len(parts) > 1 else {a.name for a in node.names}
            elif isinstance(node, ast.Import):
                deps |= {a.name.split(".")[1] for a in node.names if a.name.startswith(pkg + ".")}
        graph[f.stem] = {d for d in deps if d in mods and d != f.stem}
    return graph


def test_the_package_has_no_import_circle():
    """No module of auv_formation_env reaches itself through the package's imports (issue 26):
    the physics phases do not import the metrics, the metrics do not import the core."""
    graph = _import_graph("auv_formation_env")
    for start in graph:
        seen, todo = set(), list(graph[start])
        while todo:
            m = todo.pop()
            assert m != start, f"import circle through {start}"
            if m not in seen:
                seen.add(m)
                todo.extend(graph[m])
    assert "metrics" not in graph["communication"] and "core" not in graph["metrics"]
