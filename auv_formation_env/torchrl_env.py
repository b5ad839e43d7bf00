"""A native batched TorchRL env over the batched core (optional extra ``marl``: ``torchrl``).

:class:`FormationTorchEnv`'s docstring is the env's manual. It steps ``num_envs`` formations in
one kernel call per control period, with no PettingZoo adapter in between, as TorchRL's
``VmasEnv`` does for VMAS.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .checks import is_count, is_seed
from .env_core import OBS_BOUND, FormationCore, RandomizeSpec

__all__ = ["FormationTorchEnv", "GROUP"]

#: The agent group's name: every AUV of a formation is an agent of the group ``"auv"``.
GROUP = "auv"

#: Per-agent info keys and their trailing shape and dtype (the formation's ``time``,
#: ``diverged`` and ``faults_active`` are repeated for each of its agents).
_INFO = {
    "true_error": ((3,), torch.float32),
    "funnel_upper": ((3,), torch.float32),
    "funnel_lower": ((3,), torch.float32),
    "cost": ((), torch.float32),
    "saturation": ((), torch.float32),
    "prediction_error": ((), torch.float32),
    "time": ((), torch.float32),
    "diverged": ((), torch.bool),
    "faults_active": ((), torch.int64),
}

_NUMPY_DTYPE = {torch.float32: np.float32, torch.bool: np.bool_, torch.int64: np.int64}


def _sized_core(n: int, num_envs: int, kwargs: dict[str, Any]) -> FormationCore:
    """The core of a generated layered formation of ``n`` AUVs, as the PettingZoo env makes it
    for an episode of ``n`` (``pettingzoo_env.FormationParallelEnv._make_core``)."""
    from .env_core import resolve_scenario
    from .scenario import generate

    kw = dict(kwargs)
    base = resolve_scenario(kw.pop("scenario", None))
    sc = generate(n, graph="layered", horizon=kw.get("horizon") or base.horizon, dt=base.dt)
    return FormationCore(scenario=sc, num_envs=num_envs, **kw)


class FormationTorchEnv(EnvBase):
    """``num_envs`` AUV formations as one batched TorchRL env (``batch_size=[num_envs]``).

    The same formations, observations, actions, rewards and infos as the PettingZoo env
    (:class:`~auv_formation_env.pettingzoo_env.FormationParallelEnv`, whose docstring has the
    tables), laid out as TorchRL's multi-agent envs (``VmasEnv``) lay them out: one agent group
    ``"auv"`` of the N AUVs, stepped together in one call of the compiled kernel.

    ## Keys

    | key | shape | dtype | meaning |
    |---|---|---|---|
    | `("auv", "observation")` | `(B, N, 24 + 8K)` | float32 | each AUV's on-board observation |
    | `("auv", "action")` | `(B, N, 3)` | float32 | the action in `[-1, 1]` (residual by default) |
    | `("auv", "reward")` | `(B, N, 1)` | float32 | each AUV's reward |
    | `("auv", "mask")` | `(B, N)` | bool | the AUV is present (all True unless N varies) |
    | `("auv", "info", k)` | `(B, N, ...)` | | the PettingZoo env's info key `k` per agent |
    | `"state"` | `(B, 1 + 20N)` | float32 | the global true state (`FormationCore.state`) |
    | `"done"`, `"terminated"`, `"truncated"` | `(B, 1)` | bool | formation-wide episode end |

    Info keys: `true_error`, `funnel_upper`, `funnel_lower` `(B, N, 3)` [m]; `cost`,
    `saturation`, `prediction_error`, `time` [s] `(B, N)` float32; `diverged` bool and
    `faults_active` int64 `(B, N)` (the formation's, repeated per agent). Without
    `state=True` the `"state"` key is left out (it costs a little per step).

    ## Seeding and resets

    `set_seed(s)` makes formation `b`'s first episode that of the PettingZoo env reset with
    `seed=s + b`, and each later episode of formation `b` that of the PettingZoo env's next
    `reset()` without a seed: a rollout equals `num_envs` PettingZoo envs stepped side by side,
    bit for bit in float64 before the cast to float32 (a test). A reset with `"_reset"`
    `(B, 1)` restarts only those formations (TorchRL's auto-reset); the others keep their state.
    Without `set_seed`, the seeds start at 0.

    ## Arguments

    - `num_envs`: the number of formations `B` (default 64).
    - `state`: put the global state under `"state"` (default True).
    - `device`: torch device of the outputs (default `"cpu"`; the simulation runs on the CPU).
    - every other keyword is the PettingZoo env's (`scenario`, `control_period`, `action_mode`,
      `residual_authority`, `controller`, `estimator`, `reward`, `terminate_on_exit`,
      `randomize`, `horizon`, `max_neighbours`, `faults`).

    ## A variable number of AUVs

    With `randomize=RandomizeSpec(n_auv=(3, 4, 6), ...)` each episode of each formation has
    the N the PettingZoo env would draw for its seed (a generated layered formation, as there),
    and the group has `N = max(n_auv)` agents: the AUVs above an episode's N are absent,
    `("auv", "mask")` is False for them and their observation, reward and info are zero (their
    action is ignored). The state keeps its per-AUV blocks at the same indices for every N. The
    env holds one core per N choice and steps, in each, only the formations whose episode has
    that N; `max_neighbours` defaults to 2, as in the PettingZoo env. Rollouts equal the
    PettingZoo env's (a test), padded.

    ## Version History

    - v1 (0.2.0): first version, over the v1 reference (`ControllerConfig.guarded()`); a
      variable N (`randomize`'s `n_auv`) since 0.3.0.
    """

    batch_locked = True

    def __init__(
        self, num_envs: int = 64, *, state: bool = True, device: Any = "cpu", **kwargs: Any
    ) -> None:
        if not is_count(num_envs):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        spec = kwargs.get("randomize")
        if spec is True:
            spec = kwargs["randomize"] = RandomizeSpec()
        for k in ("render_mode", "max_cycles", "num_envs"):
            if k in kwargs:
                raise ValueError(f"FormationTorchEnv takes no {k!r} argument")
        super().__init__(batch_size=torch.Size([int(num_envs)]), device=device)
        b = int(num_envs)
        self._choices = tuple(spec.n_auv) if isinstance(spec, RandomizeSpec) else ()
        if self._choices:
            kwargs = {**kwargs, "max_neighbours": kwargs.get("max_neighbours", 2)}
            self.cores = {n: _sized_core(n, b, kwargs) for n in sorted(set(self._choices))}
            self.core = self.cores[max(self.cores)]  # the largest N: the group's size
        else:
            self.core = FormationCore(num_envs=b, **kwargs)
            self.cores = {self.core.n_auv: self.core}
        #: each formation's N in its current episode
        self._n = np.full(b, self.core.n_auv, dtype=np.int64)
        self._with_state = bool(state)
        self._seed = 0
        self._rngs: list[np.random.Generator | None] = [None] * b
        self._make_specs()

    # ------------------------------------------------------------------------------ specs

    def _make_specs(self) -> None:
        b, n, d = self.num_envs, self.core.n_auv, self.core.obs_dim
        dev = self.device
        info = Composite(
            {
                k: (
                    Categorical(2, shape=(b, n, *shape), dtype=dt, device=dev)
                    if dt is torch.bool
                    else Unbounded(shape=(b, n, *shape), dtype=dt, device=dev)
                )
                for k, (shape, dt) in _INFO.items()
            },
            shape=(b, n),
        )
        group = Composite(
            observation=Bounded(
                -OBS_BOUND, OBS_BOUND, shape=(b, n, d), dtype=torch.float32, device=dev
            ),
            mask=Categorical(2, shape=(b, n), dtype=torch.bool, device=dev),
            info=info,
            shape=(b, n),
        )
        obs = {GROUP: group}
        if self._with_state:
            obs["state"] = Bounded(
                -OBS_BOUND,
                OBS_BOUND,
                shape=(b, self.core.state_dim),
                dtype=torch.float32,
                device=dev,
            )
        self.observation_spec = Composite(obs, shape=(b,))
        self.action_spec = Composite(
            {
                GROUP: Composite(
                    action=Bounded(-1.0, 1.0, shape=(b, n, 3), dtype=torch.float32, device=dev),
                    shape=(b, n),
                )
            },
            shape=(b,),
        )
        self.reward_spec = Composite(
            {
                GROUP: Composite(
                    reward=Unbounded(shape=(b, n, 1), dtype=torch.float32, device=dev), shape=(b, n)
                )
            },
            shape=(b,),
        )
        flag = Categorical(2, shape=(b, 1), dtype=torch.bool, device=dev)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=(b,)
        )

    @property
    def num_envs(self) -> int:
        """The number of formations ``B``."""
        return int(self.batch_size[0])

    @property
    def n_agents(self) -> int:
        """The number of AUVs ``N`` per formation."""
        return self.core.n_auv

    # ------------------------------------------------------------------------------ API

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(np.random.default_rng().integers(0, 2**31 - 1))
        if not is_seed(seed) or not is_seed(int(seed) + self.num_envs - 1):
            raise ValueError(
                f"seed must be an integer >= 0 with seed + num_envs - 1 < 2**62, got {seed!r}"
            )
        self._seed = int(seed)
        self._rngs = [None] * self.num_envs

    def _next_seeds(self, sel: np.ndarray) -> list[int]:
        """The episode seed of each formation in ``sel`` (the PettingZoo env's rule: the
        given seed first, then draws from a stream it started)."""
        out = []
        for b in sel:
            rng = self._rngs[b]
            if rng is None:
                s = self._seed + int(b)
                self._rngs[b] = np.random.default_rng(s)
            else:
                s = int(rng.integers(0, self.core.episode_seed_high))
            out.append(s)
        return out

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.num_envs).cpu().numpy().astype(bool)
        sel = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        if sel.size:
            seeds = self._next_seeds(sel)
            if self._choices:  # each episode's N, by the PettingZoo env's rule
                for b, s in zip(sel, seeds, strict=True):
                    self._n[b] = int(np.random.default_rng([s, 5]).choice(self._choices))
            for n, core in self.cores.items():
                pick = self._n[sel] == n
                if pick.any():
                    only = np.zeros(self.num_envs, dtype=bool)
                    only[sel[pick]] = True
                    core.reset(seeds=[s for s, p in zip(seeds, pick, strict=True) if p], only=only)
        in_use = self._cores_in_use()
        obs = self._merge({n: c.observe() for n, c in in_use.items()})
        info = self._merge_info({n: c.reset_info() for n, c in in_use.items()})
        false = torch.zeros((self.num_envs, 1), dtype=torch.bool, device=self.device)
        out = {GROUP: self._group(obs, info), "done": false, "terminated": false.clone()}
        out["truncated"] = false.clone()
        if self._with_state:
            out["state"] = self._tensor(self._state())
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action"))
        a = action.detach().cpu().numpy()
        if len(self.cores) == 1:
            results = {self.core.n_auv: self.core.step(a)}
        else:
            results = {}
            for n, core in self.cores.items():
                here = self._n == n
                if here.any():
                    results[n] = core.step(np.ascontiguousarray(a[:, :n]), active=here)
        obs = self._merge({n: r.obs for n, r in results.items()})
        info = self._merge_info({n: r.info for n, r in results.items()})
        reward = self._merge({n: r.reward for n, r in results.items()})
        term = self._merge({n: r.terminated for n, r in results.items()}, per_agent=False)
        trunc = self._merge({n: r.truncated for n, r in results.items()}, per_agent=False)
        group = self._group(obs, info)
        group["reward"] = self._tensor(reward[..., None].astype(np.float32))
        term, trunc = self._tensor(term[:, None]), self._tensor(trunc[:, None])
        out = {GROUP: group, "done": term | trunc, "terminated": term, "truncated": trunc}
        if self._with_state:
            out["state"] = self._tensor(self._state())
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    # ------------------------------------------------------------------ variable N plumbing

    def _cores_in_use(self) -> dict[int, FormationCore]:
        """The cores that hold a formation's current episode, by N."""
        return {n: c for n, c in self.cores.items() if (self._n == n).any()}

    def _merge(self, parts: dict[int, np.ndarray], per_agent: bool = True) -> np.ndarray:
        """Each core's array (``(B, n, ...)`` per agent, else ``(B, ...)``), by N, into one:
        the rows of the formations whose episode has that N, zero for absent AUVs (one core:
        its array as it is)."""
        if len(self.cores) == 1:
            return next(iter(parts.values()))
        first = next(iter(parts.values()))
        lead = (self.num_envs, self.core.n_auv) if per_agent else (self.num_envs,)
        out = np.zeros(lead + first.shape[len(lead) :], dtype=first.dtype)
        for n, v in parts.items():
            rows = self._n == n
            if per_agent:
                out[rows, :n] = v[rows]
            else:
                out[rows] = v[rows]
        return out

    def _merge_info(self, parts: dict[int, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        """:meth:`_merge` of each info key (per agent, or per formation for ``time``,
        ``diverged`` and ``faults_active``)."""
        if len(self.cores) == 1:
            return next(iter(parts.values()))
        first = next(iter(parts.values()))
        return {
            k: self._merge({n: p[k] for n, p in parts.items()}, per_agent=first[k].ndim >= 2)
            for k in _INFO
        }

    def _state(self) -> np.ndarray:
        """The global state ``(B, 1 + 20 N)`` (per-AUV blocks at fixed indices)."""
        n_max = self.core.n_auv
        parts = {n: c.state(n_max) for n, c in self._cores_in_use().items()}
        return self._merge(parts, per_agent=False)

    # ------------------------------------------------------------------------------ helpers

    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        t = torch.from_numpy(np.ascontiguousarray(x))
        return t if self.device == torch.device("cpu") else t.to(self.device)

    def _group(self, obs: np.ndarray, info: dict[str, np.ndarray]) -> TensorDict:
        b, n = self.num_envs, self.core.n_auv
        tinfo = {}
        for k, (_, dt) in _INFO.items():
            v = info[k]
            if v.ndim == 1:  # the formation's: one per agent
                v = np.repeat(v[:, None], n, axis=1)
            tinfo[k] = self._tensor(v.astype(_NUMPY_DTYPE[dt], copy=False))
        if len(self.cores) == 1:
            mask = torch.ones((b, n), dtype=torch.bool, device=self.device)
        else:
            mask = self._tensor(np.arange(n)[None, :] < self._n[:, None])
        return TensorDict(
            {
                "observation": self._tensor(obs),
                "mask": mask,
                "info": TensorDict(tinfo, batch_size=(b, n), device=self.device),
            },
            batch_size=(b, n),
            device=self.device,
        )
