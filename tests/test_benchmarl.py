"""The BenchMARL task family (``baselines.benchmarl_tasks``, the ``benchmarl`` extra): one task
per benchmark tier, two MAPPO iterations through the documented command, the exported actor
equal to BenchMARL's deterministic policy and scored by ``baselines.evaluate``."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip(
    "benchmarl", reason="BenchMARL is not installed (pip install -e '.[benchmarl]')"
)

import torch  # noqa: E402

from baselines.benchmark import TIERS  # noqa: E402
from baselines.benchmarl_policy import BenchMARLPolicy, is_benchmarl_policy  # noqa: E402
from baselines.benchmarl_tasks import TASK_DIR, AuvTask, main  # noqa: E402

#: A tiny on-policy run: 2 iterations of 4 formations x 20 steps (2 s episodes).
TINY = [
    "task.horizon=2",
    "experiment.max_n_iters=2",
    "experiment.max_n_frames=null",
    "experiment.on_policy_collected_frames_per_batch=80",
    "experiment.on_policy_n_envs_per_worker=4",
    "experiment.on_policy_n_minibatch_iters=1",
    "experiment.on_policy_minibatch_size=40",
    "experiment.evaluation=false",
    "experiment.render=false",
    "experiment.loggers=[]",
    "experiment.create_json=false",
    "model.num_cells=[32,32]",
    "critic_model.num_cells=[32,32]",
]


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """torch on one thread, as a collector on 2 cores runs: with more, its OpenMP runtime
    starts a parallel region, and a process that has run one aborts on fork() (the suite's
    later fork tests, tests/test_threads.py, share this process)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def test_one_task_per_tier_with_its_yaml():
    assert [t.name.lower() for t in AuvTask] == list(TIERS)
    assert sorted(p.stem for p in TASK_DIR.glob("*.yaml")) == sorted(TIERS)
    for t in AuvTask:
        task = t.get_from_yaml()
        tier = TIERS[t.name.lower()]
        assert task.config["tier"] == tier.name
        env = task.make_env(2, seed=3)
        assert env.n_agents == tier.n_auv
        assert env.core.max_steps == round(task.config["horizon"] / task.config["control_period"])
        assert task.group_map(env) == {"auv": [f"auv_{i}" for i in range(tier.n_auv)]}
        assert list(task.observation_spec(env)["auv"].keys()) == ["observation"]


def test_a_task_refuses_unknown_settings_and_test_seeds():
    with pytest.raises(ValueError, match="unknown settings"):
        AuvTask.PAPER.get_task({"tier": "paper", "horizn": 3.0})
    with pytest.raises(ValueError, match="is not one of"):
        AuvTask.PAPER.get_task({"tier": "nope"})
    with pytest.raises(ValueError, match="test seeds"):
        AuvTask.PAPER.get_from_yaml().make_env(2, seed=10**9)
    with pytest.raises(ValueError, match="validation and test seeds"):
        AuvTask.PAPER.get_from_yaml().make_env(2, seed=5 * 10**8 - 1)  # its 2nd reaches 5e8
    assert AuvTask.PAPER.get_from_yaml().make_env(1, seed=0).core.episode_seed_high == 5 * 10**8
    with pytest.raises(ValueError, match="reward 'team' must be a number in"):
        AuvTask.PAPER.get_task({"tier": "paper", "reward_team": 2.0})
    env = AuvTask.N8.get_task({"tier": "n8", "reward_abs": 1.0, "reward_team": 0.5}).make_env(1)
    assert (env.core.reward_config.w_abs, env.core.reward_config.team) == (1.0, 0.5)


def test_mappo_two_iterations_export_and_evaluate(tmp_path, monkeypatch):
    """The documented command (2 MAPPO iterations), its exported actor acting as BenchMARL's
    deterministic policy, and ``evaluate`` scoring it on the tier like an SB3 model."""

    monkeypatch.chdir(tmp_path)  # hydra's outputs/ and BenchMARL's experiment folder
    out = tmp_path / "policy"
    torch.set_num_threads(1)
    main(["algorithm=mappo", "task=auv/paper", *TINY, f"export={out}", "seed=7"])
    assert is_benchmarl_policy(out)
    pol = BenchMARLPolicy(out)
    assert pol.meta["algorithm"] == "mappo" and pol.meta["task"] == "auv/paper"
    assert pol.meta["frames"] == 160 and pol.meta["seed"] == 7
    assert pol.observation_space.shape == (40,) and pol.action_space.shape == (3,)
    obs = np.random.default_rng(0).uniform(-1, 1, (12, 40)).astype(np.float32)
    act, _ = pol.predict(obs, deterministic=True)
    assert act.shape == (12, 3) and np.all(np.abs(act) <= 1) and np.isfinite(act).all()

    # evaluate loads the export directory itself, at the settings it records
    from baselines.benchmark import expand_policies
    from baselines.scoring import evaluate

    res = evaluate(
        str(out), TIERS["paper"].scenario(), episodes=2, seed=1_000_000_000, horizon=2.0,
        randomize=TIERS["paper"].randomize, record=False,
    )  # fmt: skip
    s = pol.env_settings
    assert res["controller"] == "ppc-guarded" and len(res["episodes"]) == 2
    assert res["control_period"] == pytest.approx(s["control_period"])
    assert res["residual_authority"] == pytest.approx(s["residual_authority"])
    assert np.isfinite(res["summary"]["iae_total"]["mean"])
    # and the benchmark takes it as a row, or a seed_K/ group of them as a seed group
    assert expand_policies([str(out)]) == [(str(out), "BenchMARL: policy", None)]
    group = tmp_path / "group"
    (group / "seed_0").mkdir(parents=True)
    for f in out.iterdir():
        (group / "seed_0" / f.name).write_bytes(f.read_bytes())
    rows = expand_policies([str(group)])
    assert rows == [(str(group / "seed_0"), "BenchMARL: group seed_0", str(group))]


def test_the_export_acts_as_benchmarl_deterministic_policy(tmp_path):
    """Python API, IPPO, per-AUV parameters: the adapter's actions equal the experiment's
    deterministic ones (BenchMARL's evaluation mode) bit for bit."""
    from benchmarl.algorithms import IppoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from baselines.benchmarl_policy import export_policy

    task = AuvTask.LOSS_20.get_task({"tier": "loss_20", "horizon": 1.0})
    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_iters, cfg.max_n_frames = 1, None
    cfg.on_policy_collected_frames_per_batch = 20
    cfg.on_policy_n_envs_per_worker = 2
    cfg.on_policy_n_minibatch_iters = 1
    cfg.on_policy_minibatch_size = 20
    cfg.share_policy_params = False
    cfg.evaluation, cfg.render, cfg.loggers, cfg.create_json = False, False, [], False
    cfg.save_folder = str(tmp_path)
    model = MlpConfig.get_from_yaml()
    model.num_cells = [16]
    exp = Experiment(task=task, algorithm_config=IppoConfig.get_from_yaml(), model_config=model,
                     critic_model_config=model, seed=0, config=cfg)  # fmt: skip
    exp.run()
    pol = BenchMARLPolicy(export_policy(exp, tmp_path / "policy"))
    assert pol.meta["share_params"] is False and pol.meta["n_agents"] == 4
    env = task.make_env(3, seed=11)
    td = env.rollout(5, break_when_any_done=False)  # random actions: varied observations
    obs = td["next", "auv", "observation"].reshape(-1, 4, 40)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        want = exp.policy(td["next"].reshape(-1))["auv", "action"].reshape(-1, 3).numpy()
    pol.n_auv = 4
    got, _ = pol.predict(obs.reshape(-1, 40).numpy())
    np.testing.assert_array_equal(got, want)
    pol.n_auv = 8
    with pytest.raises(ValueError, match="per-AUV parameters"):
        pol.predict(obs.reshape(-1, 40).numpy())
