"""The batched closed-loop simulation core: one compiled kernel for B formations of N AUVs.

:class:`Simulation` owns all mutable state of a batch: the vehicle states ``(B, N, 10)``, the
acoustic links (packets in flight, with send and arrival times), each receiver's history of
arrived messages, the estimators' and controllers' states, the Gauss-Markov currents and the
metric accumulators. The paper reproduction, ``simulate``, the PettingZoo env and the vector env
all drive this one core.

One step at ``t_k = k dt`` has two phases, A (sense and decide at ``t_k``) and B (act over
``[t_k, t_k+1)``), run by the compiled body of :mod:`auv_formation_env.kernel` (its docstring
gives them in full). :meth:`Simulation.reset` runs phase A at ``t_0``;
:meth:`Simulation.advance` runs ``n`` times B, then A at the new time, so the observation is
always current.

Delays are *receive-time* delays as in the paper: at time ``t`` a link delivers the state sent at
``t - tau(t)`` (to the step's resolution), i.e. a packet sent at ``s`` arrives at the ``a`` with
``a - tau(a) = s``. The ``acoustic`` model uses ``distance(s) / sound_speed + processing + jitter``
from the send time. Before ``t = 0`` the vehicles rested at their initial states and were
transmitting, so every receiver starts with a history of its neighbours' initial states whose
newest sample is ``tau(0)`` old.

Randomness (losses, jitter, currents) is counter-based (:mod:`auv_formation_env.rng`): the same
seed gives the same trajectory bit for bit, alone or in any batch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .actuators import ACTUATOR_ROW
from .checks import is_count, is_seed
from .communication import (
    LINK_ROW,
    pack_links,
    prestart_delays,
)
from .controllers import (
    CTL_ROW,
    LO,
    UP,
    ControllerConfig,
)
from .disturbances import GM_ROW
from .dynamics import IX_THETA, N_STATE, VEHICLE_ROW, pack_params
from .estimators import (
    ESTIMATOR_ROW,
    EstimatorConfig,
)
from .faults import FAULT_ROW, pack_faults
from .kernel import (
    _GET,
    _GET_REC,
    KERNEL_GROUPS,
    MAX_BUFFER_BYTES,
    MODES,
    OZ_ZETA,
    OZ_ZETA0,
    _body_address,
    _kernel,
    _run_group,
    scratch_size,
)
from .kernel_options import (
    Held,
    hold,
)
from .layout import (
    A_LASTV,
    LK_SETP,
    LK_SETV,
    METRICS_ROW,
    PackedRow,
)
from .metrics import (
    MetricsConfig,
)
from .rng import formation_keys
from .scenario import Scenario, ScenarioError
from .signals import signal_row
from .state import GROUPS as STATE_GROUPS
from .state import Records, Sizes
from .threads import call_kernel

#: The packed parameter rows of fixed width, by :class:`Simulation` attribute
#: (:meth:`Simulation.params_view`).
PARAM_ROWS: dict[str, PackedRow] = {
    "prm": VEHICLE_ROW,
    "act": ACTUATOR_ROW,
    "lrow": LINK_ROW,
    "gm": GM_ROW,
    "faults": FAULT_ROW,
    "ctl": CTL_ROW,
    "est": ESTIMATOR_ROW,
    "mpar": METRICS_ROW,
}
#: The packed signals (``2 + 3K`` columns, :func:`~auv_formation_env.signals.signal_row`).
SIGNAL_ROWS = ("lsig", "dsig", "osig", "leadsig")


def _as_scenarios(scenarios: Scenario | Sequence[Scenario], batch: int | None) -> list[Scenario]:
    if isinstance(scenarios, Scenario):
        return [scenarios] * (1 if batch is None else int(batch))
    out = list(scenarios)
    if not out or not all(isinstance(s, Scenario) for s in out):
        raise ScenarioError("Simulation needs a Scenario or a non-empty sequence of Scenarios")
    if batch is not None and batch != len(out):
        raise ScenarioError(f"batch={batch} but {len(out)} scenarios were given")
    first = out[0]
    for s in out[1:]:
        if s.graph != first.graph:
            raise ScenarioError("all scenarios of a batch must share the graph (N and edges)")
        if s.dt != first.dt:
            raise ScenarioError("all scenarios of a batch must share dt")
    return out


def _shared_function(values: list, what: str):
    first = values[0]
    if any(v is not first for v in values[1:]):
        raise ScenarioError(
            f"{what}: a user function must be the same object across a batch (it is tabulated once)"
        )
    return first


class Simulation:
    """B formations of one graph, advanced together by a compiled kernel.

    Args:
        scenarios: one :class:`~auv_formation_env.scenario.Scenario` (repeated ``batch``
            times) or one per formation (same graph and ``dt``; anything else may differ).
        controller: the reference controller's settings.
        estimator: the neighbour-state estimator's settings.
        batch: number of formations ``B`` when one scenario is given (default 1).
        seeds: one integer seed per formation ``(B,)``; default ``scenario.seed + b``.
        mode: ``"reference"`` (actions ignored), ``"residual"`` (action added to the reference
            command before the actuator) or ``"direct"`` (action is the command) [N, N m].
        metrics: thresholds of the in-kernel metrics.
        max_steps: steps the user-function tables cover (default: the horizon).
        buffer_delay: size the link buffers for delays up to this [s] (default: the scenarios'
            bounds); needed when :meth:`set_scenario` will bring longer delays.

    Attributes (arrays are the simulation's own, changed in place; copy before keeping):
        state: ``(B, N, 10)`` true states ``[eta, nu]`` (the array ``x``).
        t: current time [s]; ``k`` the step index; ``times`` ``(B,)`` [s] and
            ``step_index`` ``(B,)`` int64 per formation (``t = step_index * dt``).
        state_groups: the mutable state, one dataclass per kernel group
            (:mod:`auv_formation_env.state`, where each array has its shape, unit and
            meaning); each array is also an attribute of the same name:
            ``plant`` (x, x0, u_ext, gm_state, status), ``control`` (u_ref, g0, g0_scored,
            zeta0, zeta1, fresh, recovered_at, aw), ``links`` (q_state, q_send, q_arr, q_head,
            q_cnt, last_arr, ge_bad, r_state, r_send, r_newest, r_n, newest_state, newest_send),
            ``estimator`` (beta, qbeta, p_sel) and ``outputs`` (o_err, o_seen, o_fun, o_w1,
            o_zeta, o_est, o_age, o_rel, o_cmd, o_app, acc, lacc, facc, o_lead, o_off; the last
            two stored in direct mode only).

    The arrays set up once from the scenarios (kernel groups ``topology`` and ``params``; ``E``
    edges, ``L`` links, ``F`` faults, ``S`` terms of a packed signal, ``T`` table rows):

    | array | shape | meaning |
    |---|---|---|
    | `edge_recv`, `edge_send` | `(E,)` | receiving and sending AUV per edge (-1: the leader) |
    | `edge_link` | `(E,)` | the edge's link (-1: from the leader) |
    | `auv_ptr`, `auv_edges` | `(N + 1,)`, `(E,)` | the edges into each AUV (CSR) |
    | `link_recv`, `link_send` | `(L,)` | receiving and sending AUV of each link |
    | `prm` | `(B, N, 17)` | packed vehicle parameters (`dynamics.VEHICLE_ROW`) |
    | `act` | `(B, N, 10)` | packed actuators (`actuators.ACTUATOR_ROW`) |
    | `lrow` | `(B, L, 12)` | packed links (`communication.LINK_ROW`) |
    | `lsig` | `(B, L, S)` | the links' delays as packed signals |
    | `dsig`, `dscale` | `(B, 5, S)`, `(B,)` | currents: packed signals and their scale |
    | `gm` | `(B, 6)` | Gauss-Markov currents (`disturbances.GM_ROW`) |
    | `osig`, `leadsig` | `(B, E, 3, S)`, `(B, 3, S)` | offsets and leader as packed signals |
    | `keys` | `(B,)` uint64 | the formations' random-stream keys (from the seeds) |
    | `faults` | `(B, F, 6)` | packed faults (`faults.FAULT_ROW`) |
    | `lead_tab`, `off_tab`, `dist_tab` | `(T, ...)` | user functions tabulated per step |
    | `ctl` | `(29,)` | packed controller (`controllers.CTL_ROW`) |
    | `est` | `(16,)` | packed estimator (`estimators.ESTIMATOR_ROW`) |
    | `mpar` | `(4,)` | packed metrics settings (`layout.METRICS_ROW`) |
    | `work_f`, `work_i` | `(B, ...)` | the kernel's scratch per formation (`scratch_size`) |

    The packed rows have named fields: :meth:`params_view` gives the structured view of one
    (no copy), e.g. ``sim.params_view("ctl")["k1"]`` ``(3,)`` [1/s] or
    ``sim.params_view("lrow")["max_delay"]`` ``(B, L)`` [s]; each row's
    :class:`~auv_formation_env.layout.PackedRow` (``PARAM_ROWS``) tabulates its fields, units
    and meanings.
    """

    def __init__(
        self,
        scenarios: Scenario | Sequence[Scenario],
        controller: ControllerConfig | None = None,
        estimator: EstimatorConfig | None = None,
        batch: int | None = None,
        seeds: Sequence[int] | np.ndarray | None = None,
        mode: str = "reference",
        metrics: MetricsConfig | None = None,
        max_steps: int | None = None,
        buffer_delay: float | None = None,
    ) -> None:
        if batch is not None and not is_count(batch):
            raise ValueError(f"batch must be an integer >= 1, got {batch!r}")
        if max_steps is not None and not is_count(max_steps):
            raise ValueError(f"max_steps must be an integer >= 1, got {max_steps!r}")
        scs = _as_scenarios(scenarios, batch)
        self.scenarios = scs
        self.controller = ControllerConfig() if controller is None else controller
        self.estimator = EstimatorConfig() if estimator is None else estimator
        if not isinstance(self.controller, ControllerConfig):
            raise TypeError("controller must be a ControllerConfig")
        if not isinstance(self.estimator, EstimatorConfig):
            raise TypeError("estimator must be an EstimatorConfig")
        if mode not in MODES:
            raise ValueError(f"mode must be one of {sorted(MODES)}, got {mode!r}")
        self.mode = mode
        self.metrics_config = MetricsConfig() if metrics is None else metrics
        sc0 = scs[0]
        self.graph = sc0.graph
        self.dt = sc0.dt
        self.n_b = len(scs)
        self.n_auv = sc0.n_auv
        n = self.n_auv
        edges = self.graph.edges
        self.n_edges = len(edges)
        self.edge_recv = np.array([i - 1 for i, _ in edges], dtype=np.int64)
        self.edge_send = np.array([j - 1 for _, j in edges], dtype=np.int64)
        link_edges = [e for e, (_, j) in enumerate(edges) if j != 0]
        self.link_edges = link_edges
        self.edge_link = np.full(self.n_edges, -1, dtype=np.int64)
        for lk, e in enumerate(link_edges):
            self.edge_link[e] = lk
        self.link_recv = self.edge_recv[link_edges].copy()
        self.link_send = self.edge_send[link_edges].copy()
        self.n_links = len(link_edges)
        order = np.argsort(self.edge_recv, kind="stable")
        self.auv_edges = order.astype(np.int64)
        self.auv_ptr = np.zeros(n + 1, dtype=np.int64)
        np.add.at(self.auv_ptr, self.edge_recv + 1, 1)
        self.auv_ptr = np.cumsum(self.auv_ptr).astype(np.int64)

        # Packed per-formation parameters.
        b = self.n_b
        self.prm = np.stack([pack_params(list(s.vehicles)) for s in scs])
        self.act = np.stack([np.stack([a.to_array() for a in s.actuators]) for s in scs])
        links_rows, links_sigs = [], []
        for s in scs:
            cfgs = [s.links[e] for e in link_edges]
            rows, sigs = pack_links(cfgs, self.dt)
            links_rows.append(rows)
            links_sigs.append(sigs)
        self.lrow = np.stack(links_rows)
        self.lsig = _stack_ragged(links_sigs)
        self.dsig = _stack_ragged([s.disturbance.packed() for s in scs])
        self.dscale = np.array([s.disturbance.scale for s in scs])
        self.gm = np.stack([s.disturbance.gm_packed() for s in scs])
        self.osig = _stack_ragged(
            [np.stack([o.packed(_max_terms(s.offsets)) for o in s.offsets]) for s in scs]
        )
        self.leadsig = _stack_ragged([s.leader.packed() for s in scs])
        horizon_steps = max(s.n_steps for s in scs) if max_steps is None else int(max_steps)
        self.max_steps = horizon_steps
        self._tabulate(scs, horizon_steps)
        n_f = max([len(s.faults) for s in scs] + [1])
        self.faults = np.stack([_pack_faults(s, n_f) for s in scs])
        self.ctl = self.controller.to_array()
        self.est = self.estimator.to_array()
        self.mpar = self.metrics_config.to_array(min(s.horizon for s in scs))

        # Buffers sized from the delay bounds.
        links = self.params_view("lrow")
        max_delay = float(links["max_delay"].max()) if self.n_links else 0.0
        # delay spikes lengthen packets' flight: size the queues for them
        spikes = [f.value for s in scs for f in s.faults if f.kind == "delay_spike"]
        max_delay += max(spikes, default=0.0)
        if buffer_delay is not None:
            if not (math.isfinite(buffer_delay) and buffer_delay >= max_delay):
                raise ValueError(
                    f"buffer_delay must be >= the scenarios' largest delay bound {max_delay:.3g} s"
                )
            max_delay = float(buffer_delay)
        min_period = int(links["period"].min()) if self.n_links else 1
        self.max_delay, self.min_period = max_delay, min_period
        self.queue_size = int(math.ceil(max_delay / (self.dt * min_period))) + 3
        span_pts = self.estimator.order + 2
        if self.estimator.order_selection == "aic":
            span_pts += self.estimator.aic_window
        span = max_delay * span_pts / self.estimator.steps
        self.history_size = int(math.ceil(span / self.estimator.spacing)) + 8
        need = (
            8.0 * len(scs) * max(1, self.n_links) * N_STATE * (self.queue_size + self.history_size)
        )
        if need > MAX_BUFFER_BYTES:
            raise ScenarioError(
                f"link buffers would need {need / 2**30:.3g} GiB: a delay bound of "
                f"{max_delay:.4g} s at dt = {self.dt:.4g} s (message period {min_period} steps) "
                f"for {len(scs)} formations x {self.n_links} links; shorten the delays (or "
                "max_delay), lengthen dt or the message period, or use fewer formations"
            )
        p = self.estimator.order
        nl = self.n_links
        # the mutable state: every array of the groups of auv_formation_env.state, under its
        # field name (the same array objects as the groups')
        sizes = Sizes(B=b, N=n, L=nl, E=self.n_edges, Q=self.queue_size, R=self.history_size, P=p)
        self.state_groups = {name: cls.zeros(sizes) for name, cls in STATE_GROUPS.items()}
        for group in self.state_groups.values():
            for name in group.names():
                setattr(self, name, getattr(group, name))
        self._no_rec = Records.empty(b, 0, n, nl)
        n_aic = p + 1 + self.estimator.aic_window if self.estimator.order_selection == "aic" else 1
        nf, ni = scratch_size(n, nl, self.n_edges, p, n_aic, self.estimator.steps)
        self.work_f = np.zeros((b, nf))  # the kernel's scratch, per formation
        self.work_i = np.zeros((b, ni), dtype=np.int64)
        self.step_index = np.zeros(b, dtype=np.int64)
        self._all = np.ones(b, dtype=np.bool_)
        self.seeds = np.zeros(b, dtype=np.int64)
        self.keys = np.zeros(b, dtype=np.uint64)
        # The kernel's array groups, taken by name once: every array of the state is created
        # above and only ever changed in place (tests/test_core.py checks that the groups still
        # hold the attributes after resets, set_scenario and steps).
        self._take_groups()
        self._body: int | None = None  # step_formation's entry point (on first call)
        self._held: Held | None = None  # the groups but run and rec, held (on first call)
        self._held_no_rec: Held | None = None  # the empty rec group, held
        self.reset(seeds)

    def __getstate__(self) -> dict:
        # the entry point and the held groups belong to this process; the groups are retaken
        state = dict(self.__dict__)
        for k in ("_body", "_held", "_held_no_rec", "_groups", "_groups_no_rec"):
            state.pop(k, None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._take_groups()
        self._body, self._held, self._held_no_rec = None, None, None

    # ---------------------------------------------------------------------------- set-up

    def _tabulate(self, scs: list[Scenario], n_steps: int) -> None:
        n = self.n_auv
        needs = (
            any(not s.leader.is_harmonic for s in scs)
            or any(not o.is_harmonic for s in scs for o in s.offsets)
            or any(s.disturbance.function is not None for s in scs)
        )
        if needs and n_steps > 50_000_000:
            raise ScenarioError(
                f"user-function signals are tabulated on the step grid; {n_steps} steps is too many"
            )
        times = np.arange(n_steps + 1) * self.dt if needs else np.zeros(0)
        self.lead_tab = np.zeros((0, 6))
        self.off_tab = np.zeros((0, self.n_edges, 6))
        self.dist_tab = np.zeros((0, n, 5))
        if any(not s.leader.is_harmonic for s in scs):
            tr = _shared_function([s.leader for s in scs], "leader")
            self.lead_tab = np.array([np.concatenate(tr(t)) for t in times])
        if any(not o.is_harmonic for s in scs for o in s.offsets):
            offs = [
                _shared_function([s.offsets[e] for s in scs], f"offset {e}")
                for e in range(self.n_edges)
            ]
            self.off_tab = np.array([[np.concatenate(o(t)) for o in offs] for t in times])
        if any(s.disturbance.function is not None for s in scs):
            fn = _shared_function([s.disturbance.function for s in scs], "disturbance function")
            tab = np.zeros((times.size, n, 5))
            for r, t in enumerate(times):
                v = np.asarray(fn(t), dtype=float)
                try:
                    tab[r] = np.broadcast_to(v, (n, 5))
                except ValueError as exc:
                    raise ScenarioError(
                        f"disturbance function must return (5,) or ({n}, 5), got {v.shape}"
                    ) from exc
            if not np.all(np.isfinite(tab)):
                raise ScenarioError("disturbance function returned NaN or inf")
            self.dist_tab = tab
        for name in ("lead_tab", "off_tab"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ScenarioError(f"a user trajectory function returned NaN or inf ({name})")

    def reset(
        self,
        seeds: Sequence[int] | np.ndarray | None = None,
        initial_states: np.ndarray | None = None,
        only: Sequence[int] | np.ndarray | None = None,
    ) -> None:
        """Restart formations at ``t = 0`` (all, or those in ``only``; the others go on).

        Args:
            seeds: one integer seed per restarted formation; default ``scenario.seed + b``.
            initial_states: ``(M, N, 10)`` initial states of the ``M`` restarted formations
                (default: their scenarios').
            only: indices ``(M,)`` or a boolean mask ``(B,)`` of the formations to restart.
        """
        b, n = self.n_b, self.n_auv
        if only is None:
            sel = np.arange(b)
        else:
            only = np.asarray(only)
            sel = np.flatnonzero(only) if only.dtype == np.bool_ else only.astype(np.int64)
            if only.dtype == np.bool_ and only.shape != (b,):
                raise ValueError(f"only: a boolean mask must have shape ({b},)")
            if sel.size and (sel.min() < 0 or sel.max() >= b):
                raise ValueError(f"only: formation indices must be in 0..{b - 1}")
        m = sel.size
        if seeds is None:
            seeds = [self.scenarios[i].seed + int(i) for i in sel]
        seeds = np.atleast_1d(np.asarray(seeds))
        if (
            seeds.shape != (m,)
            or not np.issubdtype(seeds.dtype, np.integer)
            or not all(is_seed(int(v)) for v in seeds)
        ):
            raise ValueError(
                f"seeds must be {m} integers >= 0 and < 2**62 (one per restarted formation), "
                f"got {seeds!r}"
            )
        self.seeds[sel] = seeds.astype(np.int64)
        self.keys[sel] = formation_keys(seeds)
        if initial_states is None:
            x0 = np.stack([self.scenarios[i].initial_state() for i in sel])
        else:
            x0 = np.asarray(initial_states, dtype=float)
            if x0.shape != (m, n, N_STATE):
                raise ValueError(f"initial_states must be ({m}, {n}, 10), got {x0.shape}")
            if not np.all(np.isfinite(x0)):
                raise ValueError("initial_states contains NaN or inf")
            if np.any(np.abs(x0[..., IX_THETA]) >= 0.5 * math.pi - 1e-6):
                raise ValueError("initial_states: pitch must be inside (-pi/2, pi/2) [rad]")
        self.x[sel] = x0
        self.x0[sel] = x0
        for group in self.state_groups.values():
            group.clear(sel)  # each array's reset value (auv_formation_env.state)
        # "last time outside the band": -dt means never (settling time 0)
        self.acc[sel, :, A_LASTV : A_LASTV + 3] = -self.dt
        self.lacc[sel, :, LK_SETP] = -self.dt
        self.lacc[sel, :, LK_SETV] = -self.dt
        self._fill_history(sel)
        self.beta[sel] = self.estimator.prior_coefficients()
        self.p_sel[sel] = self.estimator.order
        # Gauss-Markov currents start in their stationary distribution.
        gm_sigma = self.params_view("gm")["sigma"]
        for bb in sel:
            sigma = gm_sigma[bb]
            if np.any(sigma > 0):
                rng = np.random.default_rng(np.random.SeedSequence([int(self.seeds[bb]), 7]))
                self.gm_state[bb] = rng.standard_normal((n, 5)) * sigma
        self.step_index[sel] = 0
        mask = np.zeros(b, dtype=np.bool_)
        mask[sel] = True
        self._call(1, prepare=True, records=None, active=mask)

    def set_scenario(self, b: int, scenario: Scenario) -> None:
        """Give formation ``b`` another scenario (same graph and ``dt``; delays within the
        buffers' bound; harmonic signals only); it takes effect at its next :meth:`reset`."""
        if not 0 <= b < self.n_b:
            raise IndexError(f"formation index {b} outside the batch of {self.n_b}")
        if not isinstance(scenario, Scenario):
            raise ScenarioError("set_scenario needs a Scenario")
        if scenario.graph != self.graph or scenario.dt != self.dt:
            raise ScenarioError("set_scenario: the graph and dt must stay those of the batch")
        if (
            not scenario.leader.is_harmonic
            or any(not o.is_harmonic for o in scenario.offsets)
            or scenario.disturbance.function is not None
        ):
            raise ScenarioError("set_scenario: user functions cannot be swapped in per formation")
        cfgs = [scenario.links[e] for e in self.link_edges]
        rows, sigs = pack_links(cfgs, self.dt)
        new_links = LINK_ROW.view(rows)
        if rows.size and new_links["max_delay"].max() > self.max_delay + 1e-12:
            raise ScenarioError(
                f"set_scenario: a delay bound of {new_links['max_delay'].max():.3g} s exceeds the "
                "buffers' "
                f"{self.max_delay:.3g} s (build the Simulation with max_delay=...)"
            )
        if rows.size and new_links["period"].min() < self.min_period:
            raise ScenarioError("set_scenario: a message period is shorter than the buffers allow")
        packed = {
            "lsig": sigs,
            "dsig": scenario.disturbance.packed(),
            "osig": np.stack([o.packed(_max_terms(scenario.offsets)) for o in scenario.offsets]),
            "leadsig": scenario.leader.packed(),
        }
        for name, arr in packed.items():
            dest = getattr(self, name)
            if arr.shape[-1] > dest.shape[-1]:
                raise ScenarioError(
                    f"set_scenario: more harmonic terms than the batch was built with ({name})"
                )
            dest[b] = 0.0
            dest[b, ..., : arr.shape[-1]] = arr
        if len(scenario.faults) > self.faults.shape[1]:
            raise ScenarioError("set_scenario: more faults than the batch was built with")
        self.faults[b] = _pack_faults(scenario, self.faults.shape[1])
        self.prm[b] = pack_params(list(scenario.vehicles))
        self.act[b] = np.stack([a.to_array() for a in scenario.actuators])
        self.lrow[b] = rows
        self.dscale[b] = scenario.disturbance.scale
        self.gm[b] = scenario.disturbance.gm_packed()
        self.scenarios[b] = scenario

    def _fill_history(self, sel: np.ndarray) -> None:
        """Pre-start history: the senders rested at their initial states, newest ``tau(0)`` old."""
        rs, sp = self.history_size, self.estimator.spacing
        sel = np.asarray(sel, dtype=np.int64)
        tau0 = np.empty((sel.size, self.n_links))  # the delay at t = 0 (communication.py)
        prestart_delays(self.lrow, self.lsig, self.x0, self.link_recv, self.link_send, sel, tau0)
        x0_send = self.x0[sel][:, self.link_send]  # (M, L, 10)
        self.r_send[sel] = -tau0[:, :, None] - sp * np.arange(rs - 1, -1, -1)
        self.r_state[sel] = x0_send[:, :, None, :]
        self.newest_send[sel] = -tau0
        self.newest_state[sel] = x0_send
        self.r_newest[sel] = rs - 1
        self.r_n[sel] = rs

    # ---------------------------------------------------------------------------- stepping

    def _call(
        self,
        n_iter: int,
        prepare: bool,
        records: Records | None,
        record_every: int = 1,
        active: np.ndarray | None = None,
    ):
        rec = self._no_rec if records is None else records
        act = self._all if active is None else active
        run = _run_group(
            step_index=self.step_index,
            active=act,
            n_iter=n_iter,
            prepare=prepare,
            dt=self.dt,
            mode=MODES[self.mode],
            rec_every=record_every,
        )
        # every array is taken by its name (KERNEL_GROUPS): the call cannot misplace one
        batch = self.n_b if active is None else int(np.count_nonzero(act))
        if self._body is None:
            self._held = hold(self._groups)
            self._held_no_rec = hold(_GET_REC(self._no_rec))
            self._body = _body_address(
                self._kernel_groups(run, self._no_rec), self._held, self._held_no_rec
            )
        # every call of an env: nothing to hold anew; records: their arrays held once per call
        held_rec = self._held_no_rec if rec is self._no_rec else hold(_GET_REC(rec))
        call_kernel(_kernel, (self._body, self._held, held_rec, run), self.n_b, batch)

    def _take_groups(self) -> None:
        """Take the kernel's array groups by name (once: the arrays change in place only)."""
        self._groups = tuple(get(self) for get in _GET.values())
        named = dict(zip(_GET, self._groups, strict=True), run=(), rec=_GET_REC(self._no_rec))
        self._groups_no_rec = tuple(named[g] for g in KERNEL_GROUPS)  # every call of an env

    def _kernel_groups(self, run: tuple, rec: Records) -> tuple:
        """The body's argument: the :data:`KERNEL_GROUPS` in their order."""
        if rec is self._no_rec:
            return (run, *self._groups_no_rec[1:])
        named = dict(zip(_GET, self._groups, strict=True), run=run, rec=_GET_REC(rec))
        return tuple(named[g] for g in KERNEL_GROUPS)

    def advance(
        self,
        n_steps: int = 1,
        action: np.ndarray | None = None,
        records: Records | None = None,
        record_every: int = 1,
    ) -> None:
        """Advance every formation ``n_steps`` steps of ``dt``.

        Args:
            n_steps: number of steps, >= 1.
            action: ``(B, N, 3)`` [N, N m, N m], held over the steps: added to the reference
                command (``mode="residual"``) or used as the command (``"direct"``); ignored in
                ``"reference"`` mode. ``None`` is zero.
            records: optional :class:`Records` to write (indexed by ``k // record_every``).
            record_every: record stride in steps.
        """
        if not is_count(n_steps):
            raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
        if not is_count(record_every):
            raise ValueError(f"record_every must be an integer >= 1, got {record_every!r}")
        if action is None:
            self.u_ext[...] = 0.0
        else:
            a = np.asarray(action, dtype=float)
            if a.shape != self.u_ext.shape:
                raise ValueError(f"action must have shape {self.u_ext.shape}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError("action contains NaN or inf")
            self.u_ext[...] = a
        self._call(int(n_steps), prepare=False, records=records, record_every=record_every)

    def advance_with_u_ext(self, n_steps: int, active: np.ndarray | None = None) -> None:
        """Advance every formation (or those of the boolean mask ``active (B,)``; the others
        stay as they are) ``n_steps`` steps of ``dt`` with the external input as it stands in
        ``u_ext (B, N, 3)`` [N, N m, N m] (the envs write it in place, checked, before each
        control period; :meth:`advance` takes the input as an argument instead)."""
        if not is_count(n_steps):
            raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
        if active is not None:
            active = np.asarray(active)
            if active.dtype != np.bool_ or active.shape != (self.n_b,):
                raise ValueError(
                    f"active must be a boolean mask of shape ({self.n_b},), got dtype "
                    f"{active.dtype} and shape {active.shape}"
                )
        self._call(int(n_steps), prepare=False, records=None, active=active)

    def check(self) -> None:
        """Raise ``FloatingPointError`` naming the formations whose state became non-finite."""
        bad = np.flatnonzero(self.status >= 0)
        if bad.size:
            where = ", ".join(
                f"formation {b} at t = {self.status[b] * self.dt:.2f} s" for b in bad[:5]
            )
            raise FloatingPointError(
                f"the simulation diverged (non-finite state or pitch at +-90 deg): {where}; "
                "those formations are frozen"
            )

    def run(
        self,
        n_steps: int | None = None,
        record_every: int = 1,
        progress: bool = False,
        chunk: int = 1000,
    ) -> Records:
        """Reset-free run from the current step to ``n_steps`` (default: the horizon), recording.

        Returns:
            :class:`Records` of every ``record_every``-th step from ``t = 0`` (records before
            the current step are zero when the run does not start at ``t = 0``).
        """
        if n_steps is not None and not is_count(n_steps):
            raise ValueError(f"n_steps must be an integer >= 1 or None, got {n_steps!r}")
        if not is_count(record_every):
            raise ValueError(f"record_every must be an integer >= 1, got {record_every!r}")
        total = self.max_steps if n_steps is None else int(n_steps)
        n_rec = total // record_every + 1
        rec = Records.empty(self.n_b, n_rec, self.n_auv, self.n_links)
        # Phase A of the current step was recorded at reset; record it now.
        self._record_current(rec, record_every)
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=total - self.k, unit="step", desc="simulate", leave=False)
        while self.k < total:
            m = min(chunk, total - self.k)
            k0 = self.k
            self._call(m, prepare=False, records=rec, record_every=record_every)
            if self.k == k0 and np.all(self.status < 0):
                raise RuntimeError("the kernel stepped no formation (an internal error)")
            if bar is not None:
                bar.update(m)
            if np.any(self.status >= 0):
                break
        if bar is not None:
            bar.close()
        self.check()
        return rec

    def _record_current(self, rec: Records, every: int) -> None:
        if self.k % every:
            return
        r = self.k // every
        if r >= rec.t.size:
            return
        rec.t[r] = self.k * self.dt
        rec.state[:, r] = self.x
        rec.error[:, r] = self.o_err
        rec.seen[:, r] = self.o_seen
        rec.upper[:, r] = self.o_fun[..., UP]
        rec.lower[:, r] = self.o_fun[..., LO]
        rec.w1[:, r] = self.o_w1
        rec.zeta[:, r] = self.o_zeta[..., OZ_ZETA : OZ_ZETA + 3]
        rec.zeta0[:, r] = self.o_zeta[..., OZ_ZETA0 : OZ_ZETA0 + 3]
        truth = self.x[:, self.link_send] if self.n_links else np.zeros((self.n_b, 0, N_STATE))
        rec.pred_error[:, r] = self.o_est - truth
        rec.age[:, r] = self.o_age

    # ---------------------------------------------------------------------------- views

    @property
    def k(self) -> int:
        """Step index of formation 0 (all formations share it unless some were reset alone)."""
        return int(self.step_index[0])

    @property
    def t(self) -> float:
        """Current time [s] of formation 0 (see :attr:`times` for each formation's)."""
        return self.k * self.dt

    @property
    def times(self) -> np.ndarray:
        """Current time of each formation ``(B,)`` [s]."""
        return self.step_index * self.dt

    @property
    def state(self) -> np.ndarray:
        """True states ``(B, N, 10)`` (a view)."""
        return self.x

    def params_view(self, name: str, writable: bool = False) -> np.ndarray:
        """The packed parameter row ``name`` with named fields: a structured view, no copy.

        Args:
            name: a packed row of :data:`PARAM_ROWS` (``"prm"``, ``"act"``, ``"lrow"``,
                ``"gm"``, ``"faults"``, ``"ctl"``, ``"est"``, ``"mpar"``) or a packed signal
                (``"lsig"``, ``"dsig"``, ``"osig"``, ``"leadsig"``: fields ``bias``,
                ``slope``, ``terms (K, 3)``).
            writable: give a writable view: writing a field writes the row the kernel reads,
                exactly as writing its column does, from the next step on. Nothing is derived
                again: the buffers sized at construction (the delay bound ``max_delay`` and
                ``period`` of ``lrow``, the estimator's ``order``, ``steps`` and
                ``aic_window``) must not grow, and the reset values (``beta``, the pre-start
                history) follow the new values at the next :meth:`reset` only.

        Returns:
            The array without its last axis, with the row's structured dtype: ``prm`` gives
            ``(B, N)``, ``ctl`` a 0-d array; ``view["field"]`` is ``(..., *field shape)`` in the
            field's unit (:class:`~auv_formation_env.layout.PackedRow`'s table). Read-only
            unless ``writable``.
        """
        if name in PARAM_ROWS:
            row = PARAM_ROWS[name]
        elif name in SIGNAL_ROWS:
            row = signal_row((getattr(self, name).shape[-1] - 2) // 3)
        else:
            raise KeyError(
                f"params_view: no packed row {name!r}; rows: {sorted(PARAM_ROWS)} and signals "
                f"{list(SIGNAL_ROWS)}"
            )
        view = row.view(getattr(self, name))
        if not writable:
            view.flags.writeable = False
        return view


def _pack_faults(sc: Scenario, width: int) -> np.ndarray:
    try:
        return pack_faults(sc.faults, sc.graph.edges, sc.n_auv, width)
    except ValueError as exc:
        raise ScenarioError(f"scenario key 'faults': {exc}") from exc


def _max_terms(trajs) -> int:
    return max((h.n_terms for tr in trajs if tr.axes is not None for h in tr.axes), default=0)


def _stack_ragged(arrays: list[np.ndarray]) -> np.ndarray:
    """Stack packed signal arrays whose last dimension (``2 + 3K``) may differ (zero-padded)."""
    width = max(a.shape[-1] for a in arrays)
    out = np.zeros((len(arrays),) + arrays[0].shape[:-1] + (width,))
    for idx, a in enumerate(arrays):
        out[idx, ..., : a.shape[-1]] = a
    return out
