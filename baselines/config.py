"""Every argument of a training run, in one dataclass (printed at start, saved beside the model),
and the one registry of policy names: the reference controllers that ``evaluate`` and the
benchmark score by name (:data:`CONTROLLERS`), the benchmark's reference rows, the reference
controllers a residual policy rides on (:data:`REFERENCES`) and the shipped policy files."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import NamedTuple

from auv_formation_env import atomic
from auv_formation_env.checks import is_count, is_nonnegative
from auv_formation_env.env_core import (
    DEFAULT_SEED_HIGH,
    MAX_SLOT_HISTORY,
    MAX_SLOT_HISTORY_STRIDE,
    RandomizeSpec,
)
from auv_formation_env.scenario import Scenario

__all__ = [
    "TrainConfig",
    "TRAIN_SEED_BASE",
    "TRAIN_SEED_HIGH",
    "VALIDATION_SEED_BASE",
    "TEST_SEED_BASE",
    "Tier",
    "TIERS",
    "ControllerPolicy",
    "CONTROLLERS",
    "BENCHMARK_CONTROLLERS",
    "GAP_REFERENCE",
    "GAP_BOUND",
    "REFERENCES",
    "V0_POLICY",
    "V0_POLICY_A03",
    "SHIPPED_GROUP",
    "SPECIALISTS",
    "controller_config",
    "reference_controller",
    "HELP",
]


class ControllerPolicy(NamedTuple):
    """A policy that is a reference controller (no learned residual)."""

    #: The controller, a name of :func:`controller_config`.
    controller: str
    #: The estimator kind (:data:`auv_formation_env.estimators.KINDS`).
    estimator: str
    #: The policy's row label in the benchmark's tables.
    label: str


#: The reference controllers scored by name (``evaluate --policy NAME``, the benchmark's rows):
#: name -> controller, estimator and row label.
CONTROLLERS = {
    "reference": ControllerPolicy("ppc", "rsiop", "PPC + RSIOP (paper)"),
    "ppc-rsiop": ControllerPolicy("ppc", "rsiop", "PPC + RSIOP (paper)"),
    "ppc-guarded": ControllerPolicy("ppc-guarded", "rsiop", "PPC + RSIOP (guarded)"),
    "ppc-delayed": ControllerPolicy("ppc", "delayed", "PPC + delayed"),
    "ppc-oracle": ControllerPolicy("ppc", "oracle", "PPC (paper) + oracle"),
    "ppc-guarded-oracle": ControllerPolicy("ppc-guarded", "oracle", "PPC + oracle (bound)"),
    "backstepping": ControllerPolicy("backstepping", "delayed", "backstepping + delayed"),
}

#: The reference rows of every benchmark suite: the paper's controller, the guarded reference RL
#: rides on, and the guarded controller with true neighbour states (the bound of what better
#: information can give).
BENCHMARK_CONTROLLERS = ("reference", "ppc-guarded", "ppc-guarded-oracle")
#: A learned row's "gap closed" is measured from this reference row to :data:`GAP_BOUND`.
GAP_REFERENCE = "ppc-guarded"
#: The bound of the "gap closed" (the guarded controller with true neighbour states).
GAP_BOUND = "ppc-guarded-oracle"

#: The reference controllers a residual policy can ride on (``TrainConfig.reference``): name ->
#: the controller's name of :func:`controller_config`.
REFERENCES = {"guarded": "ppc-guarded", "paper": "ppc"}

_POLICIES = Path(__file__).parent / "policies"
#: The residual PPO policy of v0, trained on the paper's controller (residual authority 0.2);
#: scored only when named with ``--policy``.
V0_POLICY = _POLICIES / "ppo_residual" / "model.zip"
#: The second v0 policy: the same command with ``--residual-authority 0.3`` (more authority,
#: more robust with long delays and strong currents, 1-5 % worse on the paper and loss tiers).
V0_POLICY_A03 = _POLICIES / "ppo_residual_a03" / "model.zip"
#: The shipped residual policy of v1: PPO with parameter sharing trained on the guarded
#: reference with the IAE-integrand reward term (``--reward-abs 1``), one directory
#: ``seed_K/`` per training seed (each with ``model.zip`` and the ``config.json`` of its
#: documented command). The benchmark scores each seed and their aggregate. (The two v0
#: policies above, and ``policies/ppo_guarded``, trained on the guarded reference with the
#: envs' reward, are scored only when named with ``--policy``.)
SHIPPED_GROUP = _POLICIES / "ppo_guarded_iae"
#: The shipped specialists (``train --tier NAME``): one seed group per directory here, each
#: scored by the benchmark on its own tier only ("residual RL: NAME (specialist, K seeds)").
SPECIALISTS = _POLICIES / "specialists"


def controller_config(name: str):
    """The :class:`~auv_formation_env.controllers.ControllerConfig` of a controller name:
    ``"ppc"`` (the paper's), ``"ppc-guarded"`` (:meth:`ControllerConfig.guarded`) or
    ``"backstepping"``."""
    from auv_formation_env.controllers import ControllerConfig

    if name == "ppc-guarded":
        return ControllerConfig.guarded()
    return ControllerConfig(kind=name)


def reference_controller(name: str):
    """The controller of a residual policy's reference (:data:`REFERENCES`): ``"guarded"``:
    :meth:`ControllerConfig.guarded`; ``"paper"``: the paper's PPC."""
    if name not in REFERENCES:
        raise ValueError(f"reference must be one of {sorted(REFERENCES)}, got {name!r}")
    return controller_config(REFERENCES[name])


def train_distribution() -> RandomizeSpec:
    """The training distribution: the paper's formation (its time-varying offsets) with delays
    0.5-5 s, 0-50 % bursty loss, currents 0-3x and +-1 m initial offsets. The benchmark draws its
    test scenarios from seeds training never uses (:data:`TEST_SEED_BASE`)."""
    return RandomizeSpec(
        delay=(0.5, 5.0), loss=(0.0, 0.5), current_scale=(0.0, 3.0), shapes=(), initial_spread=1.0
    )


#: The paper's formation size; :func:`fleet_scenario` gives the other sizes' scenarios.
PAPER_N = 4
#: A size's vector env seeds its formations from ``seed + k * SIZE_SEED_STRIDE`` (``k``: its
#: place in ``TrainConfig.sizes``), so that sizes never share a first-episode seed.
SIZE_SEED_STRIDE = 100_000


def fleet_scenario(n: int):
    """The scenario of ``n`` AUVs: the paper's for :data:`PAPER_N`, else the wedge with the
    layered graph (the benchmark's ``n8``/``n16`` tiers and the training sizes of
    ``TrainConfig.sizes``)."""
    from auv_formation_env.scenario import builtin, generate

    if n == PAPER_N:
        return builtin("paper")
    return generate(n, shape="wedge", graph="layered", name=f"wedge{n}")


#: Training episodes draw their seeds below :data:`TRAIN_SEED_HIGH`; the validation split
#: (``benchmarks/validate.py``, checkpoint selection) starts at VALIDATION_SEED_BASE and the
#: benchmark's test seeds at TEST_SEED_BASE, so the three splits are fixed and disjoint.
#: (Runs without ``tier``, made before the bound existed, draw later episodes from
#: ``[0, 2**31 - 1)`` as they always did: their trajectories are kept bit for bit.)
TRAIN_SEED_BASE = 0
VALIDATION_SEED_BASE = 500_000_000
TRAIN_SEED_HIGH = VALIDATION_SEED_BASE
TEST_SEED_BASE = 1_000_000_000


@dataclass(frozen=True)
class Tier:
    """A benchmark tier: a base scenario and what is drawn per test episode."""

    name: str
    description: str
    n_auv: int = 4
    randomize: RandomizeSpec | None = None

    def scenario(self) -> Scenario:
        """The tier's base scenario (:func:`fleet_scenario` of its size)."""
        return fleet_scenario(self.n_auv)


def _spec(**kw) -> RandomizeSpec:
    base = dict(
        delay=None, loss=(0.0, 0.0), current_scale=(1.0, 1.0), shapes=(), initial_spread=0.0
    )
    base.update(kw)
    return RandomizeSpec(**base)


#: The benchmark's tiers (name -> :class:`Tier`); a specialist trains on one (``TrainConfig.tier``).
TIERS = {
    "paper": Tier("paper", "the paper's scenario (Section 5)"),
    "long_delays": Tier("long_delays", "delays 3-5 s", randomize=_spec(delay=(3.0, 5.0))),
    "loss_20": Tier("loss_20", "20 % bursty packet loss", randomize=_spec(loss=(0.2, 0.2))),
    "loss_50": Tier("loss_50", "50 % bursty packet loss", randomize=_spec(loss=(0.5, 0.5))),
    # the +-1 m initial offsets make its episodes differ (3x currents alone are deterministic,
    # and ten copies of one trajectory would show a CI of 0 on a tier this sensitive)
    "currents_3x": Tier(
        "currents_3x",
        "currents 3x stronger, +-1 m initial offsets",
        randomize=_spec(current_scale=(3.0, 3.0), initial_spread=1.0),
    ),
    "n8": Tier("n8", "N = 8 (wedge, layered graph)", n_auv=8, randomize=_spec(initial_spread=1.0)),
    "n16": Tier(
        "n16", "N = 16 (wedge, layered graph)", n_auv=16, randomize=_spec(initial_spread=1.0)
    ),
    "combined": Tier(
        "combined",
        "N = 8, delays 3-5 s, 50 % loss, currents 3x",
        n_auv=8,
        randomize=_spec(
            delay=(3.0, 5.0), loss=(0.5, 0.5), current_scale=(3.0, 3.0), initial_spread=1.0
        ),
    ),
}


#: Largest LSTM of a recurrent policy [cells].
MAX_LSTM = 4096
#: Bounds of the integer settings (name, lowest, highest): checked before anything is written.
#: ``batch_size`` >= 2 (PPO normalises advantages over a minibatch); ``seed`` < 2**32 (numpy's
#: legacy seeding in SB3); ``threads`` at most 256 (torch crashed at 100,000).
_INT_RANGES = (
    ("steps", 1, 10**12),
    ("num_formations", 1, 1 << 16),
    ("checkpoint_every", 1, 10**12),
    ("threads", 1, 256),
    ("n_steps", 1, 1 << 24),
    ("batch_size", 2, 1 << 24),
    ("n_epochs", 1, 10_000),
    ("buffer_size", 1, 1 << 31),
    ("learning_starts", 0, 10**12),
    ("train_freq", 1, 1 << 24),
    ("seed", 0, 2**32 - 1),
    ("lstm_hidden_size", 1, MAX_LSTM),
    ("slot_history", 0, MAX_SLOT_HISTORY),
    ("slot_history_stride", 1, MAX_SLOT_HISTORY_STRIDE),
)
#: Bounds of the real settings (name, lowest, highest, lowest excluded).
_REAL_RANGES = (
    ("horizon", 0.0, 1e7, True),
    ("control_period", 0.0, 1e4, True),
    ("residual_authority", 0.0, 1.0, True),
    ("learning_rate", 0.0, 1.0, True),
    ("gamma", 0.0, 1.0, True),
    ("log_std_init", -20.0, 5.0, False),
)
MAX_LAYERS, MAX_WIDTH = 16, 4096
#: The training algorithms (``TrainConfig.algo``).
ALGOS = ("ppo", "sac", "recurrent_ppo")


@dataclass
class TrainConfig:
    """A residual-RL training run.

    Attributes:
        algo: ``"ppo"`` or ``"sac"`` (stable-baselines3), or ``"recurrent_ppo"``
            (sb3-contrib's ``RecurrentPPO`` with an LSTM of :attr:`lstm_hidden_size` cells
            before the actor's and critic's layers: a policy with memory, for the partial
            observability of stale messages).
        scenario: ``"randomized"`` (the training distribution of :func:`train_distribution`),
            ``"paper"``, or a scenario TOML path.
        steps: total training timesteps (AUV-steps: one slot advanced one control period).
        out: output directory (model, config, checkpoints, TensorBoard logs).
        seed: seed of the policy's initialisation, the sampling and the episodes.
        num_formations: formations simulated in parallel (slots = formations x AUVs).
        horizon: training episode length [s]. 300 s, the benchmark's horizon: a policy trained
            on 60 s episodes never saw the funnel narrower than ~0.35 m and left it after
            t = 100 s (paper scenario: 9211 exit steps vs 428 when trained on 300 s).
        control_period: agent control period [s].
        residual_authority: residual scale, a fraction of each channel's limit.
        checkpoint_every: save a checkpoint every this many timesteps.
        resume: a checkpoint ``.zip`` to continue from (the step count continues), or
            ``"auto"``: the newest checkpoint in ``out/checkpoints`` if any.
        tensorboard: write TensorBoard logs under ``out/tb``.
        threads: torch threads (set once, at start).
        learning_rate: optimiser step size.
        n_steps: PPO rollout length per slot.
        batch_size: minibatch size.
        n_epochs: PPO epochs per rollout.
        gamma: discount factor.
        net_arch: hidden layer sizes of the policy and value networks.
        log_std_init: initial log standard deviation of the Gaussian policy (PPO; -2 gives a
            residual of ~3 % of the limits at first, so training starts from the reference).
        normalize_reward: scale rewards by a running estimate of the return's spread
            (``VecNormalize``, rewards only: observations are already normalised).
        buffer_size: SAC replay buffer size.
        learning_starts: SAC steps before learning starts.
        train_freq: SAC environment steps (of all slots) between gradient steps.
        reference: the reference controller the residual rides on: ``"guarded"`` (PPC +
            RSIOP with :class:`~auv_formation_env.controllers.Guards`, the v1 default) or
            ``"paper"`` (the paper's PPC + RSIOP; configs saved before it existed mean this).
        sizes: formation sizes trained on together (``scenario="randomized"`` only): 4 is the
            paper's formation, other sizes :func:`fleet_scenario`'s wedge with the layered
            graph; each size gets ``num_formations * 4 / N`` formations (rounded, at least
            one), so every size has about as many AUV slots. ``[4]`` is the single-size run of
            before.
        reward_error: ``RewardConfig.w_error`` of the training env (funnel-normalised squared
            error, clipped at 4).
        reward_effort: ``RewardConfig.w_effort`` (squared normalised residual).
        reward_exit: ``RewardConfig.exit_penalty`` (per AUV-period on or outside the funnel).
        reward_abs: ``RewardConfig.w_abs`` [1/m] (sum of the absolute true error: the IAE's
            integrand). The defaults of the four are the envs' reward; configs saved before
            these fields existed mean them.
        slot_history: the observation's slot history (``FormationCore(slot_history=)``): the
            neighbour slots as they were ``j * slot_history_stride`` control periods ago, ``j =
            1 ... slot_history``, after the v1 observation. 0 (the default, and configs saved
            before it existed): the v1 observation.
        slot_history_stride: control periods between two blocks of the history.
        oracle_slots: the observation also ends with each neighbour slot's estimation error
            (``FormationCore(oracle_slots=)``): information no AUV has on board, for an
            *upper reference* of what a residual could do with perfect knowledge of it, not
            for a policy to ship. False (the default, and configs saved before it existed).
        lstm_hidden_size: LSTM cells of a ``recurrent_ppo`` policy (one LSTM for the actor,
            one for the critic; unused by the other algorithms).
        reward_team: ``RewardConfig.team``: share of the formation's mean reward in each
            AUV's, in ``[0, 1]`` (0, each AUV's own, by default and in configs saved before it
            existed).
        tier: a benchmark tier (a key of :data:`TIERS`) to train a *specialist* on: its
            base scenario and its per-episode draws (``scenario`` stays ``"randomized"`` and
            ``sizes`` at its default or the tier's N), every episode seeded in
            ``[0, TRAIN_SEED_HIGH)``, below the validation and test seeds. ``None`` (the
            default, and configs saved before it existed): a generalist on ``scenario``.
        run_id: the run's identity (set by :func:`baselines.train.train`: a fresh run draws
            one, a resumed run keeps its own); every checkpoint carries it, and ``--resume
            auto`` only resumes checkpoints of the run in ``out``.
    """

    algo: str = "ppo"
    scenario: str = "randomized"
    steps: int = 200_000
    out: str = "runs/ppo"
    seed: int = 0
    num_formations: int = 16
    horizon: float = 300.0
    control_period: float = 0.1
    residual_authority: float = 0.2
    checkpoint_every: int = 1_000_000
    resume: str | None = None
    tensorboard: bool = True
    threads: int = 2
    learning_rate: float = 3e-4
    n_steps: int = 128
    batch_size: int = 4096
    n_epochs: int = 5
    gamma: float = 0.99
    net_arch: list[int] = field(default_factory=lambda: [64, 64])
    log_std_init: float = -2.0
    normalize_reward: bool = True
    buffer_size: int = 300_000
    learning_starts: int = 5_000
    train_freq: int = 1
    reference: str = "guarded"
    sizes: list[int] = field(default_factory=lambda: [PAPER_N])
    reward_error: float = 1.0
    reward_effort: float = 0.1
    reward_exit: float = 10.0
    reward_abs: float = 0.0
    reward_team: float = 0.0
    slot_history: int = 0
    slot_history_stride: int = 10
    oracle_slots: bool = False
    lstm_hidden_size: int = 64
    tier: str | None = None
    run_id: str | None = None

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {list(ALGOS)}, got {self.algo!r}")
        for name, lo, hi in _INT_RANGES:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
        for name in ("tensorboard", "normalize_reward", "oracle_slots"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        for name, lo, hi, lo_open in _REAL_RANGES:
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not ok or v > hi or v < lo or (lo_open and v == lo):
                side = "(" if lo_open else "["
                raise ValueError(f"{name} must be a finite number in {side}{lo}, {hi}], got {v!r}")
        arch = self.net_arch
        if (
            not isinstance(arch, (list, tuple))
            or not 1 <= len(arch) <= MAX_LAYERS
            or not all(is_count(w) and w <= MAX_WIDTH for w in arch)
        ):
            raise ValueError(
                f"net_arch must be 1 to {MAX_LAYERS} layer widths, integers in [1, {MAX_WIDTH}], "
                f"got {arch!r}"
            )
        self.net_arch = [int(w) for w in arch]
        if self.reference not in REFERENCES:
            raise ValueError(
                f"reference must be one of {sorted(REFERENCES)}, got {self.reference!r}"
            )

        sizes = self.sizes
        if (
            not isinstance(sizes, (list, tuple))
            or not sizes
            or not all(is_count(n, 2) for n in sizes)
            or len(set(sizes)) != len(sizes)
        ):
            raise ValueError(f"sizes must be distinct integers >= 2 (AUVs), got {sizes!r}")
        self.sizes = list(sizes)
        if self.sizes != [PAPER_N] and self.scenario != "randomized":
            raise ValueError(
                f"sizes {self.sizes} need scenario 'randomized' (a fixed scenario has one size), "
                f"got scenario {self.scenario!r}"
            )
        for name in ("reward_error", "reward_effort", "reward_exit", "reward_abs"):
            v = getattr(self, name)
            if not is_nonnegative(v):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (is_nonnegative(self.reward_team) and self.reward_team <= 1.0):
            raise ValueError(f"reward_team must be a number in [0, 1], got {self.reward_team!r}")
        if self.tier is not None:
            self._check_tier()

    def _check_tier(self) -> None:
        """A specialist's settings: a known tier, its own scenario and size, and first-episode
        seeds (``seed + formation``) inside the training range."""
        if self.tier not in TIERS:
            raise ValueError(f"tier must be one of {list(TIERS)}, got {self.tier!r}")
        n = TIERS[self.tier].n_auv
        if self.scenario != "randomized":
            raise ValueError(
                f"tier {self.tier!r} brings its own scenarios: leave scenario at 'randomized', "
                f"got {self.scenario!r}"
            )
        if self.sizes not in ([PAPER_N], [n]):
            raise ValueError(
                f"tier {self.tier!r} has N = {n}: sizes must be [{n}] (or left at its default), "
                f"got {self.sizes!r}"
            )
        self.sizes = [n]
        last = self.seed + self.formations_per_size()[n]
        if last > TRAIN_SEED_HIGH:
            raise ValueError(
                f"seed {self.seed}: a specialist's first episodes (seed .. seed + formations) "
                f"must stay below the validation seeds {TRAIN_SEED_HIGH}"
            )

    def episodes(self) -> tuple[Scenario | None, RandomizeSpec | None, int]:
        """``(scenario, randomize, episode_seed_high)`` of the training env: the tier's for a
        specialist (``None`` scenario: :attr:`scenario` and the size's); else ``scenario`` with
        the training distribution when ``"randomized"``, and the unbounded seed range of the
        runs made before tiers existed (their trajectories are kept)."""
        if self.tier is not None:
            t = TIERS[self.tier]
            return t.scenario(), t.randomize, TRAIN_SEED_HIGH
        spec = train_distribution() if self.scenario == "randomized" else None
        return None, spec, DEFAULT_SEED_HIGH

    def formations_per_size(self) -> dict[int, int]:
        """``{N: formations}`` of :attr:`sizes` (the same AUV-slot count for every size)."""
        return {n: max(1, round(self.num_formations * PAPER_N / n)) for n in self.sizes}

    def reward(self):
        """The training env's :class:`~auv_formation_env.env_core.RewardConfig`."""
        from auv_formation_env.env_core import RewardConfig

        return RewardConfig(
            w_error=self.reward_error,
            w_effort=self.reward_effort,
            exit_penalty=self.reward_exit,
            w_abs=self.reward_abs,
            team=self.reward_team,
        )

    def controller(self):
        """The :class:`~auv_formation_env.controllers.ControllerConfig` of ``reference``."""
        return reference_controller(self.reference)

    def to_dict(self) -> dict:
        """Plain dict (for JSON)."""
        return asdict(self)

    def save(self, path: str | Path) -> None:
        """Write the config as JSON."""
        atomic.write_text(path, json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        """Read a config written by :meth:`save` (``ValueError`` naming the file if it is not
        one)."""
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"cannot read the training config {str(path)!r}: {exc}") from exc
        if not isinstance(doc, dict):
            raise ValueError(f"{str(path)!r} is not a training config (a JSON object)")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(doc) - known)
        if unknown:
            raise ValueError(f"{str(path)!r}: unknown training setting(s) {unknown}")
        doc.setdefault("reference", "paper")  # saved before the guarded reference existed
        try:
            return cls(**doc)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{str(path)!r} is not a valid training config: {exc}") from exc


#: One command-line help line per :class:`TrainConfig` field (``train --help``; the docstring
#: above says more). argparse fills in ``%(default)s``.
HELP = {
    "algo": "algorithm: ppo or sac (stable-baselines3), or recurrent_ppo (sb3-contrib's "
    "RecurrentPPO, an LSTM policy) (default: %(default)s)",
    "slot_history": "past neighbour-slot blocks in the observation (the slots as they were j * "
    "stride control periods ago, j = 1 ... H; 0: the v1 observation) (default: %(default)s)",
    "slot_history_stride": "control periods between two blocks of --slot-history "
    "(default: %(default)s)",
    "oracle_slots": "also observe each neighbour slot's estimation error (true minus estimated "
    "point): not on board, an upper reference only (default: %(default)s)",
    "lstm_hidden_size": "LSTM cells of a recurrent_ppo policy (default: %(default)s)",
    "scenario": "training scenarios: randomized (the paper's formation with delays 0.5-5 s, "
    "0-50 %% bursty loss, currents 0-3x, +-1 m initial offsets), paper, or a scenario TOML path "
    "(default: %(default)s)",
    "steps": "total training timesteps [AUV-steps: one slot advanced one control period] "
    "(default: %(default)s)",
    "out": "output directory: model.zip, config.json, checkpoints/, tb/ (default: %(default)s)",
    "seed": "seed of the policy's initialisation, the sampling and the episodes, an integer "
    ">= 0 (default: %(default)s)",
    "num_formations": "formations simulated in parallel; SB3 slots = formations x AUVs "
    "(default: %(default)s)",
    "horizon": "training episode length [s] (default: %(default)s)",
    "control_period": "agent control period [s], a multiple of the scenario's dt "
    "(default: %(default)s)",
    "residual_authority": "residual scale, a fraction of each channel's limit, in (0, 1] "
    "(default: %(default)s)",
    "checkpoint_every": "save a checkpoint every this many timesteps [AUV-steps] "
    "(default: %(default)s)",
    "resume": "continue from a checkpoint .zip (the step count goes on), or auto: the newest "
    "intact checkpoint of the run in --out, if any (default: a fresh run)",
    "tensorboard": "write TensorBoard logs under OUT/tb (default: %(default)s)",
    "threads": "torch threads, set once at start (default: %(default)s)",
    "learning_rate": "optimiser step size (default: %(default)s)",
    "n_steps": "PPO rollout length per slot [control periods] (default: %(default)s)",
    "batch_size": "minibatch size [transitions] (default: %(default)s)",
    "n_epochs": "PPO epochs per rollout (default: %(default)s)",
    "gamma": "discount factor per control period (default: %(default)s)",
    "net_arch": "hidden layer sizes of the policy and value networks (default: 64 64)",
    "log_std_init": "initial log standard deviation of PPO's Gaussian policy; -2 gives a "
    "residual of ~3 %% of the limits at first (default: %(default)s)",
    "normalize_reward": "scale rewards by a running estimate of the return's spread "
    "(VecNormalize, rewards only) (default: %(default)s)",
    "buffer_size": "SAC replay buffer size [transitions] (default: %(default)s)",
    "learning_starts": "SAC steps before learning starts [AUV-steps] (default: %(default)s)",
    "train_freq": "SAC environment steps (of all slots) between gradient steps "
    "(default: %(default)s)",
    "sizes": "formation sizes trained on together (randomized only): 4 is the paper's "
    "formation, others the wedge with the layered graph (as the n8/n16 tiers); each size gets "
    "num_formations * 4 / N formations (default: 4)",
    "reward_error": "reward weight of the funnel-normalised squared true error, clipped at 4 "
    "(default: %(default)s)",
    "reward_effort": "reward weight of the squared normalised residual (default: %(default)s)",
    "reward_exit": "reward penalty per AUV and control period on or outside the funnel "
    "(default: %(default)s)",
    "reward_abs": "reward weight of the sum of the absolute true error [1/m], the IAE's "
    "integrand (default: %(default)s, off)",
    "reward_team": "share of the formation's mean reward in each AUV's reward, in [0, 1] "
    "(default: %(default)s, each AUV's own)",
    "tier": "train a specialist on this benchmark tier's own episodes (its scenario, size and "
    "draws; seeds below the validation range): one of " + ", ".join(TIERS) + " "
    "(default: a generalist on --scenario)",
    "reference": "the reference controller the residual rides on: guarded (PPC + RSIOP with "
    "the guards, the v1 envs' reference) or paper (the paper's PPC + RSIOP) "
    "(default: %(default)s)",
}
