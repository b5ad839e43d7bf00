"""PettingZoo, Gymnasium and vector envs over the batched core."""

from __future__ import annotations

import copy
import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test

import auv_formation_env as afe
from auv_formation_env import env_core as ec
from auv_formation_env import scenario as scn
from auv_formation_env.communication import L_MAXDELAY, LossModel
from auv_formation_env.controllers import ControllerConfig
from auv_formation_env.env_core import FormationCore, RandomizeSpec
from auv_formation_env.gym_env import FormationSingleEnv
from auv_formation_env.runner import run

SHORT = dict(horizon=20.0)


def gen(n: int, **kw):
    return scn.generate(n, graph="layered", horizon=20.0, **kw)


@pytest.mark.parametrize("n", [2, 4, 8])
@pytest.mark.parametrize("mode", ["residual", "direct", "reference"])
def test_parallel_api(n, mode):
    env = afe.parallel_env(scenario=gen(n), action_mode=mode)
    parallel_api_test(env, num_cycles=60)


def test_parallel_api_randomized_including_n():
    spec = RandomizeSpec(n_auv=(2, 4))
    env = afe.parallel_env(randomize=spec, horizon=20.0)
    parallel_api_test(env, num_cycles=60)
    sizes = set()
    for s in range(6):
        env.reset(seed=s)
        sizes.add(len(env.agents))
    assert sizes == {2, 4}
    assert env.possible_agents == ["auv_1", "auv_2", "auv_3", "auv_4"]


def test_aec_api():
    api_test(afe.env(**SHORT), num_cycles=30)


def _episode(env, seed, steps=None):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rng = np.random.default_rng(0)
    k = 0
    while env.agents and (steps is None or k < steps):
        act = {a: rng.uniform(-1, 1, 3).astype(np.float32) for a in env.agents}
        o, r, te, tr, inf = env.step(act)
        out.append((o, r, te, tr, inf))
        k += 1
    return out


def _same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same(a[k], b[k])
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _same(x, y)
    else:
        np.testing.assert_array_equal(a, b)


def test_same_seed_same_episode_bit_for_bit():
    spec = RandomizeSpec(loss=(0.1, 0.3))
    a = _episode(afe.parallel_env(randomize=spec, horizon=20.0), seed=7)
    b = _episode(afe.parallel_env(randomize=spec, horizon=20.0), seed=7)
    assert len(a) == 201  # 20 s at 0.1 s, then truncated
    _same(a, b)
    c = _episode(afe.parallel_env(randomize=spec, horizon=20.0), seed=8, steps=5)
    assert not np.array_equal(a[1][0]["auv_4"], c[1][0]["auv_4"])


@pytest.mark.parametrize("env_id", list(afe.registration.IDS))
def test_gymnasium_check_env(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, **SHORT)
    check_env(env.unwrapped)
    # no registered TimeLimit: the env truncates itself at its horizon (20 s = 200 steps)
    assert env.spec.max_episode_steps is None
    assert env.unwrapped.max_episode_steps == 200
    # the passive checker and the full checker on the wrapped env (reset infos included)
    check_env(gym.make(env_id, horizon=1.0, disable_env_checker=False).unwrapped)


@pytest.mark.parametrize("env_id", list(afe.registration.IDS))
def test_sb3_check_env(env_id):
    sb3_env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    sb3_env_checker.check_env(gym.make(env_id, **SHORT).unwrapped)


@pytest.mark.long
def test_module_id_form_works_without_prior_import():
    code = (
        "import gymnasium as gym; "
        "e = gym.make('auv_formation_env:auv_formation_env/FormationSingle-v1', horizon=5.0); "
        "o, _ = e.reset(seed=0); print(o.shape)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "(40,)" in out.stdout


@pytest.mark.parametrize("guarded", [True, False])
def test_zero_residual_reproduces_the_reference_controller(guarded):
    """A zero residual over the env's reference (v1: the guarded one; the paper's one argument
    away) equals the closed-loop runner of that controller to 1e-9."""
    sc = scn.paper()
    ctl = ControllerConfig.guarded() if guarded else ControllerConfig()
    ref = run(sc, ctl, record_every=10)
    env = (
        afe.parallel_env(scenario=sc) if guarded else afe.parallel_env(scenario=sc, controller=ctl)
    )
    env.reset(seed=0)
    zero = {a: np.zeros(3, dtype=np.float32) for a in env.agents}
    errs = []
    while env.agents:
        _, _, _, _, info = env.step(zero)
        errs.append(np.stack([info[a]["true_error"] for a in sorted(info)]))
    errs = np.stack(errs)  # (3000, N, 3) at t = 0.1, 0.2, ...
    assert errs.shape[0] == 3000
    np.testing.assert_allclose(errs, ref.records.error[0, 1:], rtol=0, atol=1e-9)


def test_vector_env_equals_single_envs_bit_for_bit():
    spec = RandomizeSpec(loss=(0.1, 0.3))
    seeds = [3, 4, 5]
    vec = gym.make_vec(
        "auv_formation_env/FormationSingle-v1",
        num_envs=3,
        vectorization_mode="vector_entry_point",
        randomize=spec,
        horizon=20.0,
    )
    singles = [FormationSingleEnv(randomize=spec, horizon=20.0) for _ in seeds]
    ov, _ = vec.reset(seed=seeds)
    os_ = [e.reset(seed=s)[0] for e, s in zip(singles, seeds, strict=True)]
    np.testing.assert_array_equal(ov, np.stack(os_))
    rng = np.random.default_rng(1)
    for _ in range(50):
        act = rng.uniform(-1, 1, (3, 3)).astype(np.float32)
        ov, rv, tv, _, _ = vec.step(act)
        for b, e in enumerate(singles):
            o, r, t, _, _ = e.step(act[b])
            np.testing.assert_array_equal(ov[b], o)
            assert rv[b] == r and tv[b] == t


def test_vector_env_truncates_and_autoresets_next_step():
    vec = gym.make_vec(
        "auv_formation_env/Formation-v1", num_envs=2, vectorization_mode="vector_entry_point"
    )
    assert vec.unwrapped.max_episode_steps == 3000
    vec = gym.make_vec(
        "auv_formation_env/Formation-v1",
        num_envs=2,
        vectorization_mode="vector_entry_point",
        max_episode_steps=5,
    )
    first, _ = vec.reset(seed=0)
    a = np.zeros((2, 12), dtype=np.float32)
    for _ in range(4):
        _, _, _, tr, _ = vec.step(a)
        assert not tr.any()
    _, _, _, tr, _ = vec.step(a)
    assert tr.all()
    obs, r, te, tr, _ = vec.step(a)  # the reset step
    np.testing.assert_array_equal(obs, first)
    assert not tr.any() and not te.any() and np.all(r == 0.0)


def test_bad_actions():
    env = afe.parallel_env(**SHORT)
    env.reset(seed=0)
    good = {a: np.zeros(3, dtype=np.float32) for a in env.agents}
    with pytest.raises(ValueError, match="shape"):
        env.step({**good, "auv_1": np.zeros(4)})
    with pytest.raises(ValueError, match="numeric"):
        env.step({**good, "auv_1": np.array(["a", "b", "c"])})
    with pytest.raises(ValueError, match="unknown"):
        env.step({**good, "auv_9": np.zeros(3)})
    with pytest.raises(ValueError, match="missing"):
        env.step({"auv_1": np.zeros(3)})
    before = env.core.sim.x.copy()
    with pytest.raises(ValueError, match="NaN"):
        env.step({**good, "auv_2": np.array([np.nan, 0, 0])})
    np.testing.assert_array_equal(env.core.sim.x, before)  # never reached the state
    # out of range: clipped to [-1, 1]
    a = FormationCore(**SHORT)
    b = FormationCore(**SHORT)
    a.reset(seeds=[0])
    b.reset(seeds=[0])
    big = np.full((1, 4, 3), 1e6)
    one = np.ones((1, 4, 3))
    np.testing.assert_array_equal(a.step(big).obs, b.step(one).obs)
    # any real dtype and memory layout is accepted and means the same action
    ref = FormationCore(**SHORT)
    ref.reset(seeds=[0])
    want = ref.step(np.full((1, 4, 3), 0.5)).obs
    for arr in (
        np.full((1, 4, 3), 0.5, dtype=np.float16),
        np.full((1, 4, 3), 0.5, dtype=">f8"),
        np.full((3, 4, 1), 0.5, dtype=np.float32).transpose(2, 1, 0),
    ):
        c = FormationCore(**SHORT)
        c.reset(seeds=[0])
        np.testing.assert_array_equal(c.step(arr).obs, want)


def test_pickle_and_deepcopy_continue_identically():
    env = afe.parallel_env(randomize=RandomizeSpec(loss=(0.2, 0.2)), **SHORT)
    env.reset(seed=3)
    act = {a: np.full(3, 0.3, dtype=np.float32) for a in env.agents}
    for _ in range(5):
        env.step(act)
    by_pickle = pickle.loads(pickle.dumps(env))
    by_copy = copy.deepcopy(env)
    ref = env.step(act)
    _same(by_pickle.step(act), ref)
    _same(by_copy.step(act), ref)


def test_rgb_array_render_headless():
    env = afe.parallel_env(render_mode="rgb_array", **SHORT)
    env.reset(seed=0)
    env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 0  # something was drawn
    g = gym.make("auv_formation_env/Formation-v1", render_mode="rgb_array", **SHORT)
    g.reset(seed=0)
    assert g.render().shape == frame.shape
    env.close()


def test_observation_layout_and_bounds():
    core = FormationCore()
    obs = core.reset(seeds=[0])
    assert obs.shape == (1, 4, 40) and obs.dtype == np.float32
    o = obs[0]
    np.testing.assert_allclose(o[:, 1], 1.0)  # cos(theta) at level start
    # perceived error / funnel: the initial errors sit inside (5.1 m side)
    e0 = core.sim.o_seen[0]
    rho = np.where(e0 >= 0, core.sim.o_fun[0, ..., 0], core.sim.o_fun[0, ..., 1])
    np.testing.assert_allclose(o[:, 9:12], e0 / rho, rtol=1e-6)
    # AUV1's only slot is the leader (age 0, mask 1); AUV4 has two delayed neighbours
    assert o[0, 24 + 6] == 0.0 and o[0, 24 + 7] == 1.0 and o[0, 32 + 7] == 0.0
    assert o[3, 24 + 7] == 1.0 and o[3, 32 + 7] == 1.0
    assert o[3, 24 + 6] == pytest.approx(1.75 / 5.0, abs=0.01)  # tau42(0) = 1.75 s
    # slot errors sum to the perceived error
    np.testing.assert_allclose(10 * (o[3, 24:27] + o[3, 32:35]), e0[3], atol=1e-5)


def test_function_trajectories_are_observed_as_the_controllers_use_them():
    # A Python-function leader and offsets are tabulated on the step grid; the observation's
    # neighbour slots must use those tables (as the controllers do), not the harmonic rows.
    from auv_formation_env.formation import Trajectory

    sc = scn.paper().replace(horizon=20.0)
    lead, offs = sc.leader, sc.offsets

    def wrap(traj):
        return Trajectory(function=lambda t: traj(t))

    fn = sc.replace(leader=wrap(lead), offsets=tuple(wrap(o) for o in offs))
    a, b = FormationCore(sc), FormationCore(fn)
    np.testing.assert_allclose(b.reset(seeds=[0]), a.reset(seeds=[0]), atol=1e-5)
    zero = np.zeros((1, 4, 3))
    for _ in range(20):
        ra, rb = a.step(zero), b.step(zero)
    np.testing.assert_allclose(rb.obs, ra.obs, atol=1e-5)
    o, seen = rb.obs[0], b.sim.o_seen[0]
    np.testing.assert_allclose(10 * (o[:, 24:27] + o[:, 32:35]), seen, atol=1e-5)


def test_reward_formula():
    core = FormationCore(**SHORT)
    core.reset(seeds=[0])
    a = np.full((1, 4, 3), 0.5)
    r = core.step(a)
    e = r.info["true_error"]
    rho = np.where(e >= 0, r.info["funnel_upper"], r.info["funnel_lower"])
    want = -np.minimum((e / rho) ** 2, 4).mean(-1) - 0.1 * 0.25 - 10.0 * r.info["cost"]
    np.testing.assert_allclose(r.reward, want)


def test_prediction_error_info_is_the_mean_over_incoming_links():
    core = FormationCore(**SHORT)
    core.reset(seeds=[0])
    for _ in range(30):  # 3 s: the forecasts are off while the neighbours accelerate
        r = core.step(np.zeros((1, 4, 3)))
    s = core.sim
    pe = np.linalg.norm(s.o_est[0, :, :3] - s.x[0, s.link_send, :3], axis=-1)  # links 2<-1,
    want = np.array([0.0, pe[0], pe[1], 0.5 * (pe[2] + pe[3])])  # 3<-1, 4<-2, 4<-3
    np.testing.assert_allclose(r.info["prediction_error"][0], want, rtol=1e-12)
    assert want[1] > 0.1  # a real forecast error, not zeros


def test_terminate_on_exit_and_cost():
    # direct mode with full reverse thrust drives the formation out of its funnel
    env = afe.parallel_env(action_mode="direct", terminate_on_exit=True, **SHORT)
    env.reset(seed=0)
    act = {a: np.array([-1.0, 0.0, 0.0], dtype=np.float32) for a in env.agents}
    for _ in range(200):
        _, _, term, _, info = env.step(act)
        if any(term.values()):
            break
    assert all(term.values())
    assert max(i["cost"] for i in info.values()) == 1.0


def test_bad_env_arguments():
    with pytest.raises(ValueError, match="action_mode"):
        afe.parallel_env(action_mode="torque")
    with pytest.raises(ValueError, match="multiple"):
        afe.parallel_env(control_period=0.015)
    with pytest.raises(ValueError, match="residual_authority"):
        afe.parallel_env(residual_authority=2.0)
    with pytest.raises(ValueError, match="randomize"):
        RandomizeSpec(loss=(0.5, 0.2))
    for n in ((0,), (True,), (2, 1.5)):
        with pytest.raises(ValueError, match="'n_auv' must hold integers >= 1"):
            RandomizeSpec(n_auv=n)
    with pytest.raises(ValueError, match="learner"):
        gym.make("auv_formation_env/FormationSingle-v1", learner=9)
    with pytest.raises(scn.ScenarioError):
        afe.parallel_env(scenario="no/such/file.toml")
    for cp in (float("inf"), float("nan"), True, 0.0, -0.1):
        with pytest.raises(ValueError, match="control_period must be a finite number"):
            FormationCore(control_period=cp)
    with pytest.raises(ValueError, match="shorter than one control period"):
        FormationCore(horizon=0.05)
    for k in (0, 0.5, "2", True):
        with pytest.raises(ValueError, match="max_neighbours must be an integer"):
            FormationCore(max_neighbours=k)


def test_parallel_env_seed_must_be_a_non_negative_integer():
    env = afe.parallel_env(**SHORT)
    for bad in (True, -1, 1.5, "3"):
        with pytest.raises(ValueError, match="seed must be an integer >= 0"):
            env.reset(seed=bad)
    # options are accepted and ignored, as PettingZoo's API test requires
    a = env.reset(seed=2, options={"anything": 1})[0]
    b = env.reset(seed=2)[0]
    assert all(np.array_equal(a[k], b[k]) for k in a)


def test_randomized_bursty_loss_keeps_its_mean_rate_up_to_the_largest_allowed():
    from auv_formation_env.env_core import BURST_MAX_RATE, BURST_P_BAD_GOOD, draw_scenario

    base = scn.paper()
    for rate in (0.3, BURST_MAX_RATE):
        sc = draw_scenario(base, RandomizeSpec(loss=(rate, rate)), np.random.default_rng(0))
        for link in sc.links:
            if link is None:
                continue
            lm = link.loss
            assert lm.model == "gilbert_elliott" and lm.p_bad_good == BURST_P_BAD_GOOD
            assert 0.0 <= lm.p_good_bad <= 1.0
            # stationary fraction of time in the bad (all-lost) state
            assert lm.p_good_bad / (lm.p_good_bad + lm.p_bad_good) == pytest.approx(rate)
    # above it the good->bad probability would exceed 1: refused when the spec is made, naming
    # the limit, instead of failing inside the loss model at the first draw
    with pytest.raises(ValueError, match="at most 0.8333"):
        RandomizeSpec(loss=(0.5, 0.9))
    sc = draw_scenario(base, RandomizeSpec(loss=(0.9, 0.9), bursty=False), np.random.default_rng(0))
    assert {ln.loss.model for ln in sc.links if ln is not None} == {"bernoulli"}
    for bad in ((1.0, 2.0, 3.0), "1-2", (1.0,), None):
        with pytest.raises(ValueError, match="'loss' must be a \\(low, high\\) pair"):
            RandomizeSpec(loss=bad)


def test_seeds_must_be_non_negative_integers_everywhere():
    core = FormationCore(num_envs=2, **SHORT)
    for bad in ([0, 1.5], [0, True], [0, "1"], [0], 3, "01"):
        with pytest.raises(ValueError, match="seeds"):
            core.reset(seeds=bad)
    vec = gym.make_vec("auv_formation_env/Formation-v1", num_envs=2, **SHORT)
    for bad in (1.5, "a", -1, True):
        with pytest.raises(
            ValueError, match="seed must be an integer >= 0 and <= 2\\*\\*62 - 2 .*a list of 2"
        ):
            vec.reset(seed=bad)
    with pytest.raises(ValueError, match="2 integer seeds >= 0"):
        vec.reset(seed=[1, 2.5])
    # a list, a tuple and an integer array of the same seeds are the same reset
    a = vec.reset(seed=[3, 4])[0]
    b = vec.reset(seed=(3, 4))[0]
    c = vec.reset(seed=np.array([3, 4]))[0]
    d = vec.reset(seed=3)[0]  # s, s + 1, ...
    assert np.array_equal(a, b) and np.array_equal(a, c) and np.array_equal(a, d)


def test_reset_mask_must_be_one_boolean_per_formation():
    core = FormationCore(num_envs=3, **SHORT)
    core.reset(seeds=[0, 1, 2])
    x0 = core.sim.x.copy()
    core.step(np.zeros((3, core.n_auv, 3)))
    # indices (a common slip for a mask) or a short mask would restart the wrong formations
    for bad in (np.array([2]), np.array([True]), [0, 1, 1], np.ones((3, 1), dtype=bool)):
        with pytest.raises(ValueError, match="boolean mask of shape \\(3,\\)"):
            core.reset(only=bad)
    core.reset(seeds=[1], only=np.array([False, True, False]))
    assert np.array_equal(core.sim.x[1], x0[1])
    assert not np.array_equal(core.sim.x[0], x0[0])


def test_randomized_scenarios_vary_and_stay_inside_the_funnel_at_start():
    core = FormationCore(num_envs=16, randomize=True, **SHORT)
    core.reset(seeds=list(range(16)))
    s = core.sim
    e, fun = s.o_err, s.o_fun
    assert np.all(e < fun[..., 0]) and np.all(e > -fun[..., 1])
    assert len(set(np.round(s.lrow[:, 0, L_MAXDELAY], 6))) > 8  # delays (so their bounds) differ
    assert len(set(np.round(s.dscale, 6))) > 8  # current strength differs
    assert isinstance(s.scenarios[0].links[1].loss, LossModel)


def test_human_render_mode_runs_headless():
    import matplotlib

    matplotlib.use("Agg")
    env = afe.parallel_env(render_mode="human", horizon=0.3)
    env.reset(seed=0)
    while env.agents:
        env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
    assert env.render() is None
    env.close()


# ------------------------------------------------------------------ infos (issue 16)

INFO_TYPES = {
    "true_error": np.ndarray,
    "funnel_upper": np.ndarray,
    "funnel_lower": np.ndarray,
    "cost": float,
    "saturation": float,
    "prediction_error": float,
    "time": float,
    "diverged": bool,
    "faults_active": int,
}


def test_reset_infos_carry_the_step_keys_in_every_adapter():
    from auv_formation_env.env_core import INFO_KEYS

    assert tuple(INFO_TYPES) == INFO_KEYS
    pz = afe.parallel_env(**SHORT)
    _, reset_infos = pz.reset(seed=0)
    _, _, _, _, step_infos = pz.step({a: np.zeros(3, dtype=np.float32) for a in pz.agents})
    assert set(reset_infos) == set(pz.possible_agents) == set(step_infos)
    for infos in (reset_infos, step_infos):
        for info in infos.values():
            assert list(info) == list(INFO_KEYS)
            for k, t in INFO_TYPES.items():
                assert type(info[k]) is t, k
                if t is np.ndarray:
                    assert info[k].shape == (3,) and info[k].dtype == np.float64
    first = reset_infos["auv_4"]
    assert first["time"] == 0.0 and first["cost"] == 0.0 and first["saturation"] == 0.0
    assert first["diverged"] is False and first["faults_active"] == 0
    # the state's quantities are the initial ones (not zeros): AUV4's error starts at 3 m
    core = FormationCore(**SHORT)
    core.reset(seeds=[0])
    np.testing.assert_array_equal(first["true_error"], core.sim.o_err[0, 3])
    np.testing.assert_array_equal(first["funnel_upper"], core.sim.o_fun[0, 3, :, 0])
    assert np.all(first["funnel_upper"] > 0) and np.any(first["true_error"] != 0)
    assert step_infos["auv_4"]["time"] == pytest.approx(0.1)
    # Gymnasium: the same keys at reset and step, the learner's values
    g = gym.make("auv_formation_env/FormationSingle-v1", **SHORT)
    _, gi = g.reset(seed=0)
    _, _, _, _, gs = g.step(np.zeros(3, dtype=np.float32))
    for info, want in ((gi, first), (gs, step_infos["auv_4"])):
        assert list(info) == list(INFO_KEYS)
        _same(info, want)
        assert all(type(info[k]) is t for k, t in INFO_TYPES.items())
    # centralised: every AUV's values
    c = gym.make("auv_formation_env/Formation-v1", **SHORT)
    _, ci = c.reset(seed=0)
    assert list(ci) == list(INFO_KEYS)
    assert ci["true_error"].shape == (4, 3) and ci["cost"].shape == (4,)
    np.testing.assert_array_equal(ci["true_error"][3], first["true_error"])
    assert type(ci["time"]) is float and type(ci["diverged"]) is bool


def test_reset_infos_count_the_faults_active_at_the_start():
    fault = dict(kind="actuator_gain", auv=2, channel="T1", start=0.0, duration=5.0, value=0.5)
    env = afe.parallel_env(faults=[fault], **SHORT)
    _, infos = env.reset(seed=0)
    assert infos["auv_1"]["faults_active"] == 1
    assert afe.parallel_env(**SHORT).reset(seed=0)[1]["auv_1"]["faults_active"] == 0


def test_variable_n_reset_reports_every_possible_agent_and_steps_only_present_ones():
    spec = RandomizeSpec(n_auv=(2, 4))
    env = afe.parallel_env(randomize=spec, horizon=1.0)
    seed = next(s for s in range(50) if (env.reset(seed=s), len(env.agents))[1] == 2)
    obs, infos = env.reset(seed=seed)
    assert env.agents == ["auv_1", "auv_2"]
    assert set(obs) == set(infos) == set(env.possible_agents)
    for a in ("auv_3", "auv_4"):  # absent: zero observation, every key zero
        assert obs[a].shape == (40,) and obs[a].dtype == np.float32 and not obs[a].any()
        assert list(infos[a]) == list(infos["auv_1"])
        assert all(not np.any(v) for v in infos[a].values())
        assert all(type(infos[a][k]) is type(infos["auv_1"][k]) for k in infos[a])
    assert obs["auv_1"].any()
    # actions of absent agents are ignored; unknown names are refused
    act = {a: np.zeros(3, dtype=np.float32) for a in env.possible_agents}
    o, r, te, tr, inf = env.step(act)
    for d in (o, r, te, tr, inf):
        assert set(d) == {"auv_1", "auv_2"}
    with pytest.raises(ValueError, match="unknown agents \\['auv_5'\\]"):
        env.step({**act, "auv_5": np.zeros(3)})
    # the AEC view's reset infos hold the present agents only (no conversion warning)
    import warnings

    aec = afe.env(randomize=spec, horizon=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        aec.reset(seed=seed)
    assert set(aec.infos) == set(aec.agents) == {"auv_1", "auv_2"}
    assert list(aec.infos["auv_1"]) == list(infos["auv_1"])


# ------------------------------------------------------------------ episode length


def _steps_to_end(env, action, limit=100):
    env.reset(seed=0)
    for k in range(1, limit + 1):
        _, _, te, tr, _ = env.step(action)
        if te or tr:
            assert tr and not te
            return k
    return None


def test_horizon_and_control_period_decide_the_truncation_step_everywhere():
    from auv_formation_env.gym_env import FormationEnv

    single = np.zeros(3, dtype=np.float32)
    central = np.zeros(12, dtype=np.float32)
    for env_id, a in (("auv_formation_env/FormationSingle-v1", single),
                      ("auv_formation_env/Formation-v1", central)):  # fmt: skip
        assert _steps_to_end(gym.make(env_id, horizon=1.0), a) == 10
        assert _steps_to_end(gym.make(env_id, horizon=1.0, control_period=0.2), a) == 5
        # the paper's 300 s at 0.2 s: 1500 steps (stepping 5 of them checks the count is used)
        long = gym.make(env_id, control_period=0.2)
        assert long.spec.max_episode_steps is None
        assert long.unwrapped.max_episode_steps == long.unwrapped.core.max_steps == 1500
        assert gym.make(env_id).unwrapped.max_episode_steps == 3000  # default unchanged
        assert gym.make(env_id, horizon=600.0).unwrapped.max_episode_steps == 6000
        # Gymnasium's own max_episode_steps (TimeLimit) still ends episodes at N
        tl = gym.make(env_id, horizon=1.0, max_episode_steps=4)
        assert tl.spec.max_episode_steps == 4 and _steps_to_end(tl, a) == 4
    # direct construction truncates too
    assert _steps_to_end(FormationSingleEnv(horizon=1.0), single) == 10
    assert _steps_to_end(FormationEnv(horizon=1.0), central) == 10
    assert _steps_to_end(FormationSingleEnv(horizon=1.0, max_episode_steps=3), single) == 3
    with pytest.warns(UserWarning, match="longer than the horizon.*horizon=2"):
        e = FormationSingleEnv(horizon=1.0, max_episode_steps=20)
    assert e.max_episode_steps == 10
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="max_episode_steps must be an integer >= 1"):
            FormationSingleEnv(horizon=1.0, max_episode_steps=bad)


def _vec_steps_to_end(vec, limit=100):
    vec.reset(seed=0)
    a = np.zeros(vec.action_space.shape, dtype=np.float32)
    for k in range(1, limit + 1):
        _, _, te, tr, _ = vec.step(a)
        if (te | tr).any():
            assert tr.all() and not te.any()
            return k
    return None


@pytest.mark.parametrize("mode", ["sync", "vector_entry_point"])
def test_make_vec_truncates_at_the_horizon_in_every_mode(mode):
    env_id = "auv_formation_env/FormationSingle-v1"
    kw = dict(num_envs=2, vectorization_mode=mode)
    assert _vec_steps_to_end(gym.make_vec(env_id, horizon=1.0, **kw)) == 10
    assert _vec_steps_to_end(gym.make_vec(env_id, horizon=1.0, control_period=0.2, **kw)) == 5
    assert _vec_steps_to_end(gym.make_vec(env_id, horizon=1.0, max_episode_steps=3, **kw)) == 3
    if mode == "vector_entry_point":
        v = gym.make_vec(env_id, control_period=0.2, **kw)
        assert v.unwrapped.max_episode_steps == 1500


def test_pettingzoo_max_cycles():
    from pettingzoo.test import max_cycles_test

    max_cycles_test(afe)  # PettingZoo's own test: parallel_env/env(max_cycles=4)
    env = afe.parallel_env(max_cycles=7)
    assert env.max_cycles == 7 and env.core.horizon == pytest.approx(0.7)
    assert len(_episode(env, seed=0)) == 8  # reset + 7 steps
    assert afe.parallel_env(max_cycles=1500, control_period=0.2).core.max_steps == 1500
    assert afe.parallel_env(control_period=0.2).max_cycles == 1500
    assert afe.parallel_env(horizon=2.0, max_cycles=20).max_cycles == 20  # they agree
    with pytest.raises(ValueError, match="horizon=3.0 s and max_cycles=20 .* contradict"):
        afe.parallel_env(horizon=3.0, max_cycles=20)
    with pytest.raises(ValueError, match="contradict"):
        afe.env(horizon=3.0, max_cycles=20)
    for bad in (0, 1.5, "5", True):
        with pytest.raises(ValueError, match="max_cycles must be an integer >= 1"):
            afe.parallel_env(max_cycles=bad)
    # set after construction (as PettingZoo's API test does): from the next reset on
    env.max_cycles = 3
    assert env.max_cycles == 3 and len(_episode(env, seed=0)) == 4
    with pytest.raises(ValueError, match="max_cycles must be an integer >= 1"):
        env.max_cycles = 0
    var = afe.parallel_env(randomize=RandomizeSpec(n_auv=(2, 4)), max_cycles=5)
    for s in range(4):
        assert len(_episode(var, seed=s)) == 6


# ------------------------------------------------------------------ lifetime


@pytest.mark.long
def test_spaces_do_not_keep_envs_alive():
    import gc
    import weakref

    from auv_formation_env.gym_env import FormationSingleVectorEnv

    makers = [
        lambda: afe.parallel_env(**SHORT),
        lambda: afe.env(**SHORT),
        lambda: FormationSingleEnv(**SHORT),
        lambda: FormationSingleVectorEnv(num_envs=2, **SHORT),
    ]
    for make in makers:
        refs = []
        for _ in range(5):
            e = make()
            target = e.unwrapped if hasattr(e, "unwrapped") else e
            if hasattr(target, "possible_agents"):
                target.reset(seed=0)
                for a in target.possible_agents:  # what API tests and wrappers call
                    assert target.observation_space(a) is target.observation_space(a)
                    assert target.action_space(a) is target.action_space(a)
            refs.append(weakref.ref(target))
            del e, target
        gc.collect()
        assert [r() for r in refs] == [None] * 5


def test_spaces_of_unknown_agents_are_refused():
    env = afe.parallel_env(**SHORT)
    for space in (env.observation_space, env.action_space):
        with pytest.raises(ValueError, match="unknown agent 'auv_9'; the agents are"):
            space("auv_9")


# ------------------------------------------------------------------ vector == sync


def _compare_vec(a, b, steps, seed=5, act_seed=0):
    oa, ia = a.reset(seed=seed)
    ob, ib = b.reset(seed=seed)
    np.testing.assert_array_equal(oa, ob)
    _same_infos(ia, ib)
    rng = np.random.default_rng(act_seed)
    ends = 0
    for _ in range(steps):
        act = rng.uniform(-1, 1, a.action_space.shape).astype(np.float32)
        ra, rb = a.step(act), b.step(act)
        for x, y in zip(ra[:4], rb[:4], strict=True):
            np.testing.assert_array_equal(x, y)
            assert np.asarray(x).dtype == np.asarray(y).dtype
        _same_infos(ra[4], rb[4])
        ends += int(ra[3].sum())
    return ends


def _same_infos(a, b):
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k


@pytest.mark.parametrize("env_id", list(afe.registration.IDS))
def test_vector_env_equals_sync_across_autoresets_with_randomize(env_id):
    kw = dict(num_envs=3, randomize=True, horizon=0.5)
    vec = gym.make_vec(env_id, vectorization_mode="vector_entry_point", **kw)
    sync = gym.make_vec(env_id, vectorization_mode="sync", **kw)
    # 5-step episodes, each followed by its reset step: 18 steps end three episodes per env
    # and restart them with seeds drawn from the formations' streams
    assert _compare_vec(vec, sync, 18) == 3 * 3
    # the info masks are SyncVectorEnv's
    _, info = vec.reset(seed=0)
    assert {k for k in info if not k.startswith("_")} == set(afe.env_core.INFO_KEYS)
    assert all(info[f"_{k}"].dtype == np.bool_ and info[f"_{k}"].all() for k in INFO_TYPES)
    # unseeded resets continue the streams of the last seeds in both
    vec.reset(seed=[7, 8, 9])
    sync.reset(seed=[7, 8, 9])
    np.testing.assert_array_equal(vec.reset()[0], sync.reset()[0])


# ------------------------------------------------------------- AEC actions, bounded seeds

AEC_BAD = [
    (np.array([np.nan, 0.0, 0.0], dtype=np.float32), "auv_.* contains NaN or inf"),
    (np.array([0.0, np.inf, 0.0]), "auv_.* contains NaN or inf"),
    (np.zeros(4, dtype=np.float32), "auv_.* must have shape \\(3,\\), got \\(4,\\)"),
    (np.array(["a", "b", "c"]), "auv_.* must be numeric"),
    ([0.0, [1.0, 2.0], 0.0], "auv_.* must be a finite numeric array of shape \\(3,\\)"),
    (None, "auv_.* must have shape \\(3,\\)"),
]


def _aec_cycle(aec, action):
    """One full cycle of the AEC env (every live agent steps ``action``); the last() of each."""
    out = []
    for _ in range(len(aec.agents)):
        aec.step(action)
        out.append(aec.last())
    return out


@pytest.mark.parametrize("bad_agent", ["auv_1", "auv_3", "auv_4"])
@pytest.mark.parametrize(("bad", "match"), AEC_BAD, ids=lambda v: str(v)[:12])
def test_aec_refuses_a_bad_action_at_the_step_of_its_agent_and_stays_usable(bad_agent, bad, match):
    aec = afe.env(**SHORT)
    ref = afe.env(**SHORT)
    aec.reset(seed=1)
    ref.reset(seed=1)
    half = np.full(3, 0.5, dtype=np.float32)
    for _ in range(2):
        while aec.agent_selection != bad_agent:
            aec.step(half)
            ref.step(half)
        # refused at this agent's own step, naming it; the agent is still to act
        with pytest.raises(ValueError, match=match.replace("auv_.*", bad_agent)):
            aec.step(bad)
        assert aec.agent_selection == bad_agent
        # it steps again with a valid action and the cycle is a clean env's
        aec.step(half)
        ref.step(half)
        _same(aec.last(), ref.last())
        # the next cycles run (the buffer holds no stale bad action)
        _same(_aec_cycle(aec, half), _aec_cycle(ref, half))


def test_aec_buffers_copies_of_the_actions():
    aec = afe.env(**SHORT)
    ref = afe.env(**SHORT)
    aec.reset(seed=0)
    ref.reset(seed=0)
    a = np.full(3, 0.25, dtype=np.float32)
    aec.step(a)
    ref.step(a.copy())
    a[:] = np.nan  # the caller reuses its array: the buffered action keeps its value
    for _ in range(3):
        aec.step(np.zeros(3, dtype=np.float32))
        ref.step(np.zeros(3, dtype=np.float32))
    _same(aec.last(), ref.last())


def test_parallel_env_bad_action_errors_name_the_agent():
    env = afe.parallel_env(**SHORT)
    env.reset(seed=0)
    good = {a: np.zeros(3, dtype=np.float32) for a in env.agents}
    for bad, match in AEC_BAD:
        with pytest.raises(ValueError, match=match.replace("auv_.*", "auv_3")):
            env.step({**good, "auv_3": bad})
    env.step(good)  # still usable


def _seed_adapter(kind):
    """(env, reset(seed), step()) for one adapter, randomised so that seeds matter."""
    from auv_formation_env.gym_env import FormationEnv, FormationVectorEnv

    kw = dict(randomize=True, **SHORT)
    rng = np.random.default_rng(0)
    if kind in ("parallel", "aec"):
        env = afe.parallel_env(**kw) if kind == "parallel" else afe.env(**kw)
        if kind == "parallel":

            def step():
                return env.step({a: rng.uniform(-1, 1, 3) for a in env.agents})

            return env, lambda s: env.reset(seed=s), step
        return env, lambda s: env.reset(seed=s), lambda: _aec_cycle(env, rng.uniform(-1, 1, 3))
    if kind == "core":
        env = FormationCore(num_envs=2, **kw)
        big = [3, 2**63]  # one good seed and one out of range: refused as a whole
        return (
            env,
            lambda s: env.reset(seeds=None if s is None else (big if s == 2**63 else [s, s + 1])),
            lambda: vars(env.step(rng.uniform(-1, 1, (2, env.n_auv, 3)))),
        )
    env = {
        "single": lambda: FormationSingleEnv(**kw),
        "central": lambda: FormationEnv(**kw),
        "vector": lambda: FormationVectorEnv(num_envs=2, **kw),
    }[kind]()
    shape = env.action_space.shape
    return env, lambda s: env.reset(seed=s), lambda: env.step(rng.uniform(-1, 1, shape))


@pytest.mark.parametrize("kind", ["parallel", "aec", "single", "central", "vector", "core"])
def test_a_refused_seed_leaves_the_env_as_a_fresh_one(kind):
    # the same history with and without refused resets (2**63 used to wrap to a negative int64
    # deep in the simulation, after the env's seed streams and scenario had been replaced)
    ops = [("reset", 0), ("steps", 3), ("steps", 3), ("reset", None), ("steps", 3)]
    dirty = [("bad", 2**63)] + ops[:2] + [("bad", 2**63)] + ops[2:4] + [("bad", 2**62)] + ops[4:]
    outs = []
    for plan in (ops, dirty):
        env, reset, step = _seed_adapter(kind)
        out = []
        for op, arg in plan:
            if op == "bad":
                with pytest.raises(ValueError, match="2\\*\\*62"):
                    reset(arg)
            elif op == "reset":
                out.append(reset(arg))
            else:
                out.extend(step() for _ in range(arg))
        outs.append(out)
    _same(*outs)


def test_seeds_up_to_the_bound_are_accepted_everywhere():
    from auv_formation_env.gym_env import FormationVectorEnv

    top = 2**62 - 1
    afe.parallel_env(**SHORT).reset(seed=top)
    afe.env(**SHORT).reset(seed=np.int64(top))
    FormationSingleEnv(**SHORT).reset(seed=np.int64(top))  # numpy integers too
    FormationCore(**SHORT).reset(seeds=[top])
    vec = FormationVectorEnv(num_envs=3, **SHORT)
    vec.reset(seed=2**62 - 3)  # formations get s, s + 1, s + 2 < 2**62
    vec.reset(seed=[top, 0, top])
    with pytest.raises(ValueError, match="<= 2\\*\\*62 - 3 \\(formation b gets seed \\+ b"):
        vec.reset(seed=2**62 - 2)
    with pytest.raises(ValueError, match="3 integer seeds >= 0 and < 2\\*\\*62"):
        vec.reset(seed=[0, 1, 2**62])


def test_aec_refused_first_reset_does_not_count_as_a_reset():
    aec = afe.env(**SHORT)
    with pytest.raises(ValueError, match="seed must be an integer >= 0 and < 2\\*\\*62"):
        aec.reset(seed=2**63)
    # PettingZoo's order check still applies (the env has no episode to step)
    with pytest.raises(AssertionError, match="reset\\(\\) needs to be called before step"):
        aec.step(np.zeros(3, dtype=np.float32))
    aec.reset(seed=0)
    aec.step(np.zeros(3, dtype=np.float32))


@pytest.mark.parametrize("version,guarded", [("v1", True), ("v0", False)])
def test_versions_pick_their_reference(version, guarded):
    """-v1 rides on the guarded reference, -v0 keeps the paper's controller."""
    env = gym.make(f"auv_formation_env/Formation-{version}", horizon=1.0)
    assert (env.unwrapped.core.controller.guards is not None) is guarded
    env.close()


def test_one_action_mode_table_and_the_observation_layout():
    """env_core's action modes are the core's table (issue 17); the observation's length gives
    back its number of neighbour slots."""
    from auv_formation_env import core as core_mod

    assert ec.ACTION_MODES is core_mod.MODES
    for mode in ("residual", "direct", "reference"):
        c = FormationCore(num_envs=1, action_mode=mode, **SHORT)
        assert c.sim.mode == mode
    assert ec.OWN == ec.OB_UREF + 3 and ec.SLOT == ec.SL_USED + 1
    for k in (1, 2, 5):
        assert ec.obs_slots(ec.OWN + ec.SLOT * k) == k
    assert ec.obs_slots(ec.OWN) is None and ec.obs_slots(ec.OWN + ec.SLOT + 1) is None
    c = FormationCore(num_envs=2, **SHORT)
    c.reset(seeds=[1, 2])
    assert c.state().shape == (2, c.state_dim) and c.state_dim == c.n_auv * ec.STATE_PER_AUV + 1
    assert c.state(6).shape == (2, 1 + 6 * ec.STATE_PER_AUV)
    with pytest.raises(ValueError, match="n_max must be >= the formation's N"):
        c.state(3)


def test_state_blocks_sit_at_the_same_indices_for_any_n():
    """AUV k's block of env.state() starts at 1 + 20k for N = 3, 4 and 6 (one env drawing N),
    holds that AUV's true quantities, and is zero for absent AUVs; the docstring's table
    names those indices."""
    from auv_formation_env.controllers import LO, UP

    env = afe.parallel_env(randomize=RandomizeSpec(n_auv=(3, 4, 6)), horizon=1.0)
    seen = set()
    for seed in range(40):
        env.reset(seed=seed)
        for _ in range(3):
            env.step({a: np.full(3, 0.3, np.float32) for a in env.agents})
        core, st = env.core, env.state()
        n, per = core.n_auv, ec.STATE_PER_AUV
        assert st.shape == (1 + 6 * per,) and per == 20 and ec.ST_AUV == 1
        s = core.sim
        lead = s.scenarios[0].leader(s.times[0])[0]
        np.testing.assert_allclose(st[ec.ST_TIME], s.times[0] / core.horizon, rtol=1e-6)
        for k in range(6):
            blk = st[1 + per * k : 1 + per * (k + 1)]
            if k >= n:
                assert not blk.any()
                continue
            assert blk[ec.SB_PRESENT] == 1.0
            pos = (s.x[0, k, :3] - lead) / 100.0
            np.testing.assert_allclose(blk[ec.SB_X : ec.SB_X + 3], pos, rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(blk[ec.SB_X + 3 : ec.SB_X + 10], s.x[0, k, 3:], rtol=1e-5)
            e, fun = s.o_err[0, k], s.o_fun[0, k]
            rho = np.where(e >= 0, fun[:, UP], fun[:, LO])
            np.testing.assert_allclose(blk[ec.SB_ERR : ec.SB_ERR + 3], e / rho, rtol=1e-5)
            g0l = core.controller.g0_large
            np.testing.assert_allclose(blk[ec.SB_FUN :], fun.reshape(6) / g0l, rtol=1e-5)
        seen.add(n)
        if seen == {3, 4, 6}:
            break
    assert seen == {3, 4, 6}
    doc = ec.FormationCore.state.__doc__
    for lo, hi in ((ec.SB_X, ec.SB_X + 2), (ec.SB_X + 3, ec.SB_ERR - 1)):
        assert f"| {1 + lo} + {per}k ... {1 + hi} + {per}k |" in doc
    assert f"| {1 + ec.SB_PRESENT} + {per}k |" in doc
    assert f"| {1 + ec.SB_ERR} + {per}k ... {1 + ec.SB_ERR + 2} + {per}k |" in doc
    assert f"| {1 + ec.SB_FUN} + {per}k ... {per} + {per}k |" in doc


def test_absent_at_reset_reports_every_possible_agent_or_the_present_ones():
    spec = RandomizeSpec(n_auv=(2, 4))
    for mode, want_all in (("zeros", True), ("omit", False)):
        env = afe.parallel_env(randomize=spec, horizon=0.5, absent_at_reset=mode)
        for seed in range(10):
            obs, infos = env.reset(seed=seed)
            want = env.possible_agents if want_all else env.agents
            assert list(obs) == want and list(infos) == want
    with pytest.raises(ValueError, match="absent_at_reset must be 'zeros'"):
        afe.parallel_env(absent_at_reset="drop")


@pytest.mark.long
def test_a_pickled_env_steps_in_another_process(tmp_path):
    """The compiled entry point and holders belong to one process: a pickle carries neither, so
    a fresh interpreter steps the unpickled env to the same bits (it used to carry an address)."""
    env = afe.parallel_env(**SHORT)
    env.reset(seed=2)
    act = {a: np.full(3, 0.2, dtype=np.float32) for a in env.agents}
    env.step(act)
    (tmp_path / "env.pkl").write_bytes(pickle.dumps(env))
    want = np.stack(list(env.step(act)[0].values()))
    code = (
        "import pickle, sys, numpy as np\n"
        "env = pickle.loads(open(sys.argv[1], 'rb').read())\n"
        "act = {a: np.full(3, 0.2, dtype=np.float32) for a in env.agents}\n"
        "np.save(sys.argv[2], np.stack(list(env.step(act)[0].values())))\n"
    )
    out = tmp_path / "obs.npy"
    subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "env.pkl"), str(out)], check=True, timeout=600
    )
    assert np.load(out).tobytes() == want.tobytes()


def test_fewer_neighbour_slots_than_an_auv_hears_is_an_error_naming_it():
    """Issue 27, item 11: max_neighbours below an AUV's in-degree used to drop neighbours from
    its observation silently (the paper's AUV4 hears AUV2 and AUV3)."""
    with pytest.raises(ValueError, match=r"max_neighbours=1, but AUV 4 hears 2 neighbours"):
        FormationCore(max_neighbours=1, **SHORT)
    with pytest.raises(ValueError, match="give max_neighbours >= 2"):
        afe.parallel_env(max_neighbours=1)
    assert FormationCore(max_neighbours=3, **SHORT).n_slots == 3  # more slots: padded, allowed


@pytest.mark.parametrize("cls", ["FormationEnv", "FormationSingleEnv"])
def test_a_raw_gym_env_refuses_steps_before_reset_and_after_the_end(cls):
    """Issue 27, item 14: the raw classes (no Gymnasium wrappers) used to step before reset()
    and past truncation."""
    from auv_formation_env import gym_env

    env = getattr(gym_env, cls)(horizon=0.3)
    a = np.zeros(env.action_space.shape, np.float32)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(a)
    env.reset(seed=0)
    ends = [env.step(a)[3] for _ in range(3)]
    assert ends == [False, False, True]
    with pytest.raises(RuntimeError, match="finished episode"):
        env.step(a)
    env.reset()
    env.step(a)  # a new episode steps again


def test_one_env_stepped_from_several_threads_never_overruns_its_episode():
    """Issue 27, item 14: four threads stepping one env took 53 steps in a 50-step episode."""
    import threading

    env = afe.parallel_env(max_cycles=50)
    env.reset(seed=0)
    act = {a: np.zeros(3, np.float32) for a in env.possible_agents}
    env._busy.acquire()  # another thread's step is running
    with pytest.raises(RuntimeError, match="being stepped by another thread"):
        env.step(act)
    env._busy.release()
    done = []

    def worker():
        while True:
            try:
                env.step(act)
                done.append(1)
            except RuntimeError as exc:
                if "finished episode" in str(exc):
                    return

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert len(done) == 50 and not env.agents
    assert pickle.loads(pickle.dumps(env))._busy.acquire(blocking=False)  # a copy: its own lock
