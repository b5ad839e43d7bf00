"""The documentation holds: the docs site builds with warnings as errors, each env's documented
observation layout is the code's, every command-line option says what it is, and every Python
code block of the README, the getting-started page and the controllers page runs.

The observation tables live in the env classes' docstrings (the docs site's env pages are those
docstrings, rendered): these tests read the indices and the quantity of each row from there and
check the observation of a real env at those indices.
"""

from __future__ import annotations

import argparse
import importlib.util
import inspect
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from auv_formation_env.gym_env import FormationEnv, FormationSingleEnv
from auv_formation_env.pettingzoo_env import FormationParallelEnv

ROOT = Path(__file__).resolve().parents[1]

ENV_CLASSES = (FormationParallelEnv, FormationSingleEnv, FormationEnv)


# ------------------------------------------------------------------ the observation layout


def observation_table(cls: type) -> list[tuple[list[int], bool, str]]:
    """The rows of ``cls``'s documented observation table: ``(indices, per_slot, quantity)``;
    ``per_slot`` rows (``"24-26 + 8k"``) repeat for every neighbour slot ``k``."""
    doc = inspect.getdoc(cls) or ""
    part = doc.split("## Observation Space", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in part.splitlines():
        m = re.match(r"\|\s*(\d+)(?:-(\d+))?(\s*\+\s*8k)?\s*\|\s*`([^`]+)`\s*\|", line)
        if m:
            lo = int(m.group(1))
            hi = int(m.group(2) or lo)
            rows.append((list(range(lo, hi + 1)), m.group(3) is not None, m.group(4)))
    return rows


def test_the_documented_tables_are_one_layout():
    tables = [observation_table(c) for c in ENV_CLASSES]
    assert tables[0], "no observation table found in FormationParallelEnv's docstring"
    for cls, t in zip(ENV_CLASSES, tables, strict=True):
        assert t == tables[0], f"{cls.__name__}'s observation table differs"
    # the rows cover the 24 own entries and one 8-entry slot exactly once each
    own = sorted(i for idx, slot, _ in tables[0] if not slot for i in idx)
    slot = sorted(i for idx, s, _ in tables[0] if s for i in idx)
    assert own == list(range(24))
    assert slot == list(range(24, 32))


def _expected(core, b: int, i: int, quantity: str, slot: int | None, n: int) -> np.ndarray:
    """The documented ``quantity`` of AUV ``i`` (formation ``b``), computed independently of
    the env's observation code from the simulation's state (and, for the neighbour slots, from
    the true states: the env under test runs the oracle estimator, whose estimate is the truth);
    ``n`` entries."""
    from auv_formation_env.virtual_point import point, point_rate

    s = core.sim
    x = s.x[b, i]
    ns = {
        "sin": np.sin,
        "cos": np.cos,
        "abs": np.abs,
        "theta": x[3],
        "psi": x[4],
        "u": x[5],
        "v": x[6],
        "w": x[7],
        "q": x[8],
        "r": x[9],
        "e": s.o_seen[b, i],
        "upper": s.o_fun[b, i, :, 0],
        "lower": s.o_fun[b, i, :, 1],
        "g0_large": core.controller.g0_large,
        "W1": s.o_w1[b, i],
        "u_ref": s.u_ref[b, i],
        "u_max": core.u_max[b, i],
    }
    ns["rho"] = np.where(ns["e"] >= 0, ns["upper"], ns["lower"])
    if slot is not None:
        sc = s.scenarios[b]
        edges = [(k, e) for k, e in enumerate(sc.graph.edges) if e[0] == i + 1]
        if slot >= len(edges):
            return np.zeros(n)  # an unused slot: all zeros
        k, (_, j) = edges[slot]
        t = float(s.times[b])
        ell = s.prm[b, :, 16]
        d, d_dot = sc.offsets[k](t)
        y_i, y_i_dot = point(x[:5], ell[i]), point_rate(x, ell[i])
        if j == 0:
            y_j, y_j_dot = sc.leader(t)
            age = 0.0
        else:
            y_j, y_j_dot = (
                point(s.x[b, j - 1, :5], ell[j - 1]),
                point_rate(s.x[b, j - 1], ell[j - 1]),
            )
            link = [lk for lk in range(s.link_send.shape[0])
                    if s.link_send[lk] == j - 1 and s.link_recv[lk] == i]  # fmt: skip
            age = float(s.o_age[b, link[0]])
        ns.update(p_rel=y_i - y_j - d, v_rel=y_j_dot + d_dot - y_i_dot, age=age, used=1.0)
    value = eval(quantity, {"__builtins__": {}}, ns)  # the docstring's expression
    return np.clip(np.atleast_1d(np.asarray(value, dtype=float)).ravel(), -10.0, 10.0)


def _check_agent_obs(core, b: int, i: int, obs: np.ndarray, rows) -> None:
    for idx, per_slot, quantity in rows:
        slots = range(core.n_slots) if per_slot else [None]
        for k in slots:
            at = [n + 8 * k for n in idx] if per_slot else idx
            want = _expected(core, b, i, quantity, k, len(at))
            np.testing.assert_allclose(
                obs[at], want, rtol=2e-6, atol=2e-6,
                err_msg=f"AUV {i + 1}, entries {at} (`{quantity}`, slot {k})",
            )  # fmt: skip


@pytest.fixture(scope="module")
def oracle_kwargs():
    from auv_formation_env.controllers import ControllerConfig
    from auv_formation_env.estimators import EstimatorConfig

    return dict(
        controller=ControllerConfig.guarded(),
        estimator=EstimatorConfig(kind="oracle"),
        horizon=3.0,
        max_neighbours=3,  # one slot more than the paper's graph needs: an unused slot too
    )


def _run(env_step, env_reset, n_steps: int, act_shape, seed=0):
    rng = np.random.default_rng(seed)
    obs = env_reset()
    yield obs
    for _ in range(n_steps):
        obs = env_step(rng.uniform(-1.5, 1.5, act_shape))
        yield obs


def test_parallel_env_observation_is_the_documented_one(oracle_kwargs):
    rows = observation_table(FormationParallelEnv)
    env = FormationParallelEnv(**oracle_kwargs)
    core = env.core
    assert env.observation_space("auv_1").shape == (24 + 8 * 3,)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for step in range(6):
        for i, a in enumerate(env.possible_agents):
            _check_agent_obs(core, 0, i, obs[a], rows)
        if step < 5:
            acts = {a: rng.uniform(-1.5, 1.5, 3).astype(np.float32) for a in env.agents}
            obs, *_ = env.step(acts)


HISTORY_ROW = (
    "| 24 + 8K j + 8k + c | slot history | entry `24 + 8k + c` as it was `j * stride` periods ago |"
)
HISTORY_TEXT = "`j * slot_history_stride` control periods ago (zeros before the episode's start)"


def test_the_slot_history_is_the_documented_one(oracle_kwargs):
    """slot_history=H: every env class documents the row; entry ``24 + 8K j + 8k + c`` equals
    entry ``24 + 8k + c`` of the v1 observation ``j * stride`` periods before (same seed, same
    actions, an env without history beside it), zeros before the start, also after a restart."""
    for cls in ENV_CLASSES:
        assert HISTORY_ROW in (inspect.getdoc(cls) or ""), f"{cls.__name__} lacks the row"
        assert HISTORY_TEXT in " ".join((inspect.getdoc(cls) or "").split())
        assert "24 + 8K (1 + H)" in (inspect.getdoc(cls) or "")
    h, stride = 2, 3
    plain = FormationParallelEnv(**oracle_kwargs)
    hist = FormationParallelEnv(**oracle_kwargs, slot_history=h, slot_history_stride=stride)
    k = plain.core.n_slots
    base = 24 + 8 * k
    assert hist.observation_space("auv_1").shape == (base * 1 + 8 * k * h,)
    rng = np.random.default_rng(1)
    for episode in range(2):  # the second reset clears the history
        seen = [plain.reset(seed=5 + episode)[0]]
        got = [hist.reset(seed=5 + episode)[0]]
        for _ in range(9):
            acts = {a: rng.uniform(-1, 1, 3).astype(np.float32) for a in plain.agents}
            seen.append(plain.step(acts)[0])
            got.append(hist.step(acts)[0])
        for t, obs in enumerate(got):
            for a in plain.possible_agents:
                np.testing.assert_array_equal(obs[a][:base], seen[t][a])
                for j in range(1, h + 1):
                    block = obs[a][base + 8 * k * (j - 1) : base + 8 * k * j]
                    was = seen[t - j * stride][a][24:base] if t >= j * stride else 0.0
                    np.testing.assert_array_equal(block, np.broadcast_to(was, block.shape))
    for bad in (
        {"slot_history": -1},
        {"slot_history": 1.5},
        {"slot_history_stride": 0},
    ):
        with pytest.raises(ValueError, match="slot_history"):
            FormationParallelEnv(**oracle_kwargs, **bad)
    from auv_formation_env.env_core import FormationCore

    with pytest.raises(ValueError, match="would keep 1.2 GiB of slot history"):
        FormationCore(num_envs=8, slot_history=64, slot_history_stride=10_000)  # not allocated


ORACLE_ROW = (
    "| 24 + 8K (1 + H) + 6k + c | slot oracle "
    "| slot k: `(y_j - y_hat_j) / 10`, then the rate `/ 2` |"
)
ORACLE_TEXT = "The slot oracle rows exist only with `oracle_slots=True`"


def test_the_slot_oracle_is_the_documented_one(oracle_kwargs):
    """oracle_slots=True: every env class documents the row; under RSIOP, slot k's oracle block
    is the difference between the slot's relative state computed from the true states (the
    documented ``p_rel``/``v_rel`` with the estimate replaced by the truth) and the observed
    one, zeros for the leader's and unused slots; the rest of the observation is unchanged, and
    the block is zero under the oracle estimator. Placed after a slot history."""
    from auv_formation_env.estimators import EstimatorConfig

    for cls in ENV_CLASSES:
        doc = inspect.getdoc(cls) or ""
        assert ORACLE_ROW in doc, f"{cls.__name__} lacks the row"
        assert ORACLE_TEXT in " ".join(doc.split())
        assert "24 + 8K (1 + H) + 6K O" in doc
    kw = {**oracle_kwargs, "estimator": EstimatorConfig(kind="rsiop"), "horizon": 20.0}
    plain = FormationParallelEnv(**kw, slot_history=1, slot_history_stride=2)
    env = FormationParallelEnv(**kw, slot_history=1, slot_history_stride=2, oracle_slots=True)
    core, k = env.core, env.core.n_slots
    head = 24 + 8 * k * 2
    assert env.observation_space("auv_1").shape == (head + 6 * k,)
    obs, seen = env.reset(seed=4)[0], plain.reset(seed=4)[0]
    rng = np.random.default_rng(2)
    biggest = 0.0
    for _ in range(80):
        for i, a in enumerate(env.possible_agents):
            np.testing.assert_array_equal(obs[a][:head], seen[a])
            for slot in range(k):
                o = obs[a][head + 6 * slot : head + 6 * slot + 6]
                p_true = _expected(core, 0, i, "p_rel", slot, 3)
                v_true = _expected(core, 0, i, "v_rel", slot, 3)
                p_obs = obs[a][24 + 8 * slot : 27 + 8 * slot].astype(float) * 10.0
                v_obs = obs[a][27 + 8 * slot : 30 + 8 * slot].astype(float) * 2.0
                np.testing.assert_allclose(o[:3], (p_obs - p_true) / 10.0, atol=2e-6)
                np.testing.assert_allclose(o[3:], (v_true - v_obs) / 2.0, atol=2e-6)
                biggest = max(biggest, float(np.abs(o).max()))
        acts = {a: rng.uniform(-1, 1, 3).astype(np.float32) for a in env.agents}
        obs, seen = env.step(acts)[0], plain.step(acts)[0]
    assert biggest > 1e-3  # RSIOP's estimates are not the truth: the blocks were not all zero
    exact = FormationParallelEnv(**oracle_kwargs, oracle_slots=True)
    obs = exact.reset(seed=1)[0]
    for _ in range(5):
        obs = exact.step({a: np.zeros(3, np.float32) for a in exact.agents})[0]
    base = 24 + 8 * exact.core.n_slots
    assert all(not np.any(obs[a][base:]) for a in exact.possible_agents)
    with pytest.raises(ValueError, match="oracle_slots must be True or False"):
        FormationParallelEnv(**oracle_kwargs, oracle_slots=1)


def test_gymnasium_env_observations_are_the_documented_ones(oracle_kwargs):
    rows = observation_table(FormationEnv)
    central = FormationEnv(**oracle_kwargs)
    single = FormationSingleEnv(learner=4, **oracle_kwargs)
    d = central.core.obs_dim
    oc, _ = central.reset(seed=5)
    os_, _ = single.reset(seed=5)
    rng = np.random.default_rng(1)
    for step in range(4):
        for i in range(central.core.n_auv):
            _check_agent_obs(central.core, 0, i, oc[i * d : (i + 1) * d], rows)
        _check_agent_obs(single.core, 0, 3, os_, observation_table(FormationSingleEnv))
        if step < 3:
            oc, *_ = central.step(rng.uniform(-1, 1, central.action_space.shape))
            os_, *_ = single.step(rng.uniform(-1, 1, 3))


def test_documented_reward_formula(oracle_kwargs):
    """The Rewards section's formula, recomputed from the info of a step."""
    from auv_formation_env.env_core import RewardConfig

    rc = RewardConfig(w_abs=0.3)  # every term non-zero
    env = FormationParallelEnv(**oracle_kwargs, action_mode="direct", reward=rc)
    env.reset(seed=2)
    rng = np.random.default_rng(4)
    for _ in range(3):
        acts = {a: rng.uniform(-1.2, 1.2, 3) for a in env.agents}
        _, rewards, _, _, infos = env.step(acts)
        for a in env.possible_agents:
            inf, act = infos[a], np.clip(acts[a], -1, 1)
            e = inf["true_error"]
            rho = np.where(e >= 0, inf["funnel_upper"], inf["funnel_lower"])
            outside = bool(np.any((e >= inf["funnel_upper"]) | (e <= -inf["funnel_lower"])))
            r = (
                -rc.w_error * np.mean(np.minimum((e / rho) ** 2, 4.0))
                - rc.w_effort * np.mean(act**2)
                - rc.exit_penalty * outside
                - rc.w_abs * np.sum(np.abs(e))
            )
            if inf["diverged"]:
                r = -10 * rc.exit_penalty
            assert rewards[a] == pytest.approx(r, rel=1e-9, abs=1e-12)
            assert inf["cost"] == float(outside)


def test_documented_team_reward(oracle_kwargs):
    """``team``: each AUV's reward is ``(1 - team) r_i + team * mean_j r_j`` of the per-AUV
    rewards of the same step (same seed, same actions); a share outside [0, 1] is refused."""
    from auv_formation_env.env_core import RewardConfig

    own = FormationParallelEnv(**oracle_kwargs, reward=RewardConfig(w_abs=0.3))
    mixed = FormationParallelEnv(**oracle_kwargs, reward=RewardConfig(w_abs=0.3, team=0.4))
    own.reset(seed=2)
    mixed.reset(seed=2)
    rng = np.random.default_rng(4)
    for _ in range(3):
        acts = {a: rng.uniform(-1, 1, 3) for a in own.agents}
        r_own = own.step(acts)[1]
        r_mix = mixed.step(acts)[1]
        mean = np.mean([r_own[a] for a in own.possible_agents])
        for a in own.possible_agents:
            assert r_mix[a] == pytest.approx(0.6 * r_own[a] + 0.4 * mean, rel=1e-6)
        assert len({round(float(r_own[a]), 9) for a in own.possible_agents}) > 1
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="reward 'team' must be a number in \\[0, 1\\]"):
            RewardConfig(team=bad)


# ------------------------------------------------------------------ the command line


def _subcommand_parsers() -> dict[str, argparse.ArgumentParser]:
    """Every ``auv-formation`` command's parser (train, evaluate and benchmark have their own)."""
    from auv_formation_env.cli import build_parser
    from baselines import benchmark, evaluate, train

    top = build_parser()
    sub = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    out = {"auv-formation": top, **dict(sub.choices)}
    out["train"] = train.build_parser("auv-formation train")
    out["evaluate"] = evaluate.build_parser("auv-formation evaluate")
    out["benchmark"] = benchmark.build_parser("auv-formation benchmark")
    return out


def test_every_option_of_every_command_has_help():
    bare = []
    for name, parser in _subcommand_parsers().items():
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for choice in action._choices_actions:
                    if not (choice.help or "").strip():
                        bare.append(f"{name} {choice.dest}")
                continue
            if not (action.help or "").strip() or action.help == argparse.SUPPRESS:
                bare.append(f"{name} {'/'.join(action.option_strings) or action.dest}")
        parser.format_help()  # every %(default)s etc. expands
    assert not bare, f"options without help: {bare}"


def test_every_command_help_ends_with_an_example():
    for name, parser in _subcommand_parsers().items():
        text = parser.format_help().rstrip()
        last = text.splitlines()[-1].strip()
        want = "auv-formation" if name == "auv-formation" else "auv-formation " + name
        assert "example:" in text and last.startswith(want), (name, last)


# ------------------------------------------------------------------ the docs site


def test_mkdocs_build_strict(tmp_path):
    if importlib.util.find_spec("mkdocs") is None:
        pytest.skip("mkdocs is not installed (pip install -e '.[dev]' brings it)")
    r = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-6000:]
    site = tmp_path / "site"
    for page in ("index.html", "cli/index.html", "envs/pettingzoo/index.html", "model/index.html"):
        assert (site / page).is_file(), page
    cli = (site / "cli" / "index.html").read_text()
    assert "--num-formations" in cli and "--record-every" in cli
    # the packed rows' tables are generated from the code (docs/hooks.py)
    sim_page = (site / "api" / "simulation" / "index.html").read_text()
    assert "packed-rows" not in sim_page and "<code>antiwindup_decay</code>" in sim_page
    # the API pages hold the rendered docstrings, not only their titles
    for page, anchors in API_PAGES.items():
        html = (site / page / "index.html").read_text()
        for anchor in anchors:
            assert f'id="auv_formation_env.{anchor}"' in html, (page, anchor)
    # the docstrings' Sphinx roles are rendered as code (docs/hooks.py)
    for html in site.rglob("*.html"):
        assert ":class:<code>" not in html.read_text(), html.relative_to(site)


#: API pages of the docs site and objects each must render (mkdocstrings' heading anchors)
API_PAGES = {
    "api/simulation": (
        "core.Simulation",
        "core.Simulation.advance",
        "core.Simulation.params_view",
        "state.Records",
        "state.Plant",
    ),  # fmt: skip
    "api/scenario": ("scenario.Scenario", "scenario.load", "scenario.generate"),
    "api/controllers": ("controllers.ControllerConfig", "controllers.Guards"),
    "api/estimators": ("estimators.EstimatorConfig",),
    "api/runner": ("runner.run", "runner.RunResult"),
    "api/env-core": ("env_core.FormationCore", "env_core.RandomizeSpec"),
    "api/envs": ("pettingzoo_env.parallel_env", "gym_env.FormationVectorEnv"),
}


# ------------------------------------------------------------------ the code blocks

CODE_PAGES = (
    "README.md",
    "docs/getting-started.md",
    "docs/controllers.md",
    "docs/api/simulation.md",
)


def python_blocks(path: Path) -> list[str]:
    """The ```python blocks of a Markdown file (```bash and other blocks are not run)."""
    return re.findall(r"^```python\n(.*?)^```", path.read_text(), flags=re.S | re.M)


@pytest.mark.parametrize("page", CODE_PAGES)
def test_python_code_blocks_run(page, tmp_path):
    blocks = python_blocks(ROOT / page)
    assert blocks, f"{page} has no python code block"
    for k, code in enumerate(blocks):
        r = subprocess.run(
            [sys.executable, "-c", code],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=600,
            env={**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"},
        )
        assert r.returncode == 0, f"{page}, python block {k + 1}:\n{code}\n{r.stderr[-4000:]}"
