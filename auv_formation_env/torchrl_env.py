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
    | `("auv", "mask")` | `(B, N)` | bool | the AUV is present (all True: N is fixed) |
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
      `randomize`, `horizon`, `max_neighbours`, `faults`). A `randomize` with `n_auv` choices
      is refused: one batch steps one N (for a variable N use TorchRL's `PettingZooWrapper` on
      the PettingZoo env with `use_mask=True, done_on_any=False`).

    ## Version History

    - v1 (0.2.0): first version, over the v1 reference (`ControllerConfig.guarded()`).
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
        if isinstance(spec, RandomizeSpec) and spec.n_auv:
            raise ValueError(
                "FormationTorchEnv steps one N per batch, so randomize's n_auv must be empty "
                f"(got {spec.n_auv}); for a variable N use torchrl's PettingZooWrapper on "
                "auv_formation_env.parallel_env(randomize=...) with use_mask=True, "
                "done_on_any=False"
            )
        for k in ("render_mode", "max_cycles", "num_envs"):
            if k in kwargs:
                raise ValueError(f"FormationTorchEnv takes no {k!r} argument")
        super().__init__(batch_size=torch.Size([int(num_envs)]), device=device)
        self.core = FormationCore(num_envs=int(num_envs), **kwargs)
        self._with_state = bool(state)
        self._seed = 0
        self._rngs: list[np.random.Generator | None] = [None] * int(num_envs)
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
                s = int(rng.integers(0, 2**31 - 1))
            out.append(s)
        return out

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.num_envs).cpu().numpy().astype(bool)
        sel = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        if sel.size:
            self.core.reset(seeds=self._next_seeds(sel), only=None if mask is None else mask)
        obs = self.core.observe()
        info = self.core.reset_info()
        false = torch.zeros((self.num_envs, 1), dtype=torch.bool, device=self.device)
        out = {GROUP: self._group(obs, info), "done": false, "terminated": false.clone()}
        out["truncated"] = false.clone()
        if self._with_state:
            out["state"] = self._tensor(self.core.state())
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action"))
        a = action.detach().cpu().numpy()
        r = self.core.step(a)
        group = self._group(r.obs, r.info)
        group["reward"] = self._tensor(r.reward[..., None].astype(np.float32))
        term = self._tensor(r.terminated[:, None])
        trunc = self._tensor(r.truncated[:, None])
        out = {GROUP: group, "done": term | trunc, "terminated": term, "truncated": trunc}
        if self._with_state:
            out["state"] = self._tensor(self.core.state())
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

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
        mask = torch.ones((b, n), dtype=torch.bool, device=self.device)
        return TensorDict(
            {
                "observation": self._tensor(obs),
                "mask": mask,
                "info": TensorDict(tinfo, batch_size=(b, n), device=self.device),
            },
            batch_size=(b, n),
            device=self.device,
        )
