"""The packed parameter rows' named fields (issue 26): one declaration per row
(:class:`~auv_formation_env.layout.PackedRow`), the compiled code's column constants derived from
it, and :meth:`Simulation.params_view`."""

from __future__ import annotations

import numpy as np
import pytest

from auv_formation_env import (
    actuators,
    communication,
    controllers,
    disturbances,
    dynamics,
    estimators,
    faults,
    layout,
    scenario,
)
from auv_formation_env.core import PARAM_ROWS, SIGNAL_ROWS, Simulation
from auv_formation_env.layout import PackedRow

#: row -> (the module of its constants, their prefix, the width constant, names to skip)
CONSTANTS = {
    "prm": (dynamics, "P_", "N_PARAM", ()),
    "act": (actuators, "ACT_", "N_ACT", ()),
    "lrow": (communication, "L_", "N_LINKROW", ()),
    "gm": (disturbances, "GM_", "N_GM", ("GM_DRAWS",)),  # draws per step, not a column
    "faults": (faults, "F_", "N_FAULT", ()),
    "ctl": (controllers, "C_", "N_CTL", ()),
    "est": (estimators, "E_", "N_EST", ()),
    "mpar": (layout, "M_", "N_MPAR", ()),
}


@pytest.fixture(scope="module")
def sim() -> Simulation:
    sc = scenario.builtin("fault_burst_loss")
    return Simulation(sc, controller=controllers.ControllerConfig.guarded(), batch=2)


def test_every_packed_row_is_declared_once():
    assert set(CONSTANTS) == set(PARAM_ROWS)
    assert len({id(r) for r in PARAM_ROWS.values()}) == len(PARAM_ROWS)


@pytest.mark.parametrize("name", sorted(CONSTANTS))
def test_constants_cover_every_column_exactly_once(name):
    """The module's column constants are the fields' first columns, one constant per field,
    and the fields tile the row: no gap, no overlap, the width constant is the width."""
    row = PARAM_ROWS[name]
    module, prefix, width_name, skip = CONSTANTS[name]
    consts = {
        k: v
        for k, v in vars(module).items()
        if k.startswith(prefix) and k not in skip and type(v) is int
    }
    assert type(getattr(module, width_name)) is int
    assert getattr(module, width_name) == row.width
    assert row.dtype.itemsize == 8 * row.width
    by_offset = {row.offset(f): f for f in row.names}
    assert sorted(consts.values()) == sorted(by_offset), (name, consts)  # one per field
    covered = np.zeros(row.width, dtype=int)
    for f in row.names:
        covered[row.offset(f) : row.offset(f) + row.size(f)] += 1
    assert covered.tolist() == [1] * row.width  # every column exactly once


def test_row_widths_are_the_simulations(sim):
    for name, row in PARAM_ROWS.items():
        arr = getattr(sim, name)
        assert arr.dtype == np.float64 and arr.shape[-1] == row.width == row.dtype.itemsize // 8
    assert sim.prm.shape == (2, sim.n_auv, dynamics.N_PARAM)
    assert sim.ctl.shape == (controllers.N_CTL,)


def test_views_read_the_packed_values(sim):
    ctl = sim.params_view("ctl")
    assert ctl.shape == ()
    assert ctl["k1"].tolist() == list(sim.ctl[controllers.C_K1 : controllers.C_K1 + 3])
    assert ctl["k1"].tolist() == list(sim.controller.k1)
    assert float(ctl["guarded"]) == 1.0
    lrow = sim.params_view("lrow")
    assert lrow.shape == (2, sim.n_links)
    assert np.array_equal(lrow["max_delay"], sim.lrow[..., communication.L_MAXDELAY])
    prm = sim.params_view("prm")
    assert np.array_equal(prm["mass"], sim.prm[..., dynamics.P_M : dynamics.P_M + 5])
    assert np.array_equal(prm["ell"], sim.prm[..., dynamics.P_ELL])
    f = sim.params_view("faults")
    assert np.array_equal(f["kind"], sim.faults[..., faults.F_KIND])
    assert float(f["kind"][0, 0]) == faults.FK_BURST_LOSS
    for name in SIGNAL_ROWS:
        v = sim.params_view(name)
        arr = getattr(sim, name)
        assert np.array_equal(v["bias"], arr[..., 0])
        assert v["terms"].shape == arr.shape[:-1] + ((arr.shape[-1] - 2) // 3, 3)
    # no copy
    assert np.shares_memory(ctl, sim.ctl) and np.shares_memory(prm, sim.prm)


def test_views_are_read_only_unless_asked(sim):
    with pytest.raises(ValueError):
        sim.params_view("ctl")["k1"] = 0.0
    with pytest.raises(KeyError, match="no packed row"):
        sim.params_view("ctrl")


def test_writing_a_field_is_writing_its_column():
    """A run with K1 and a vehicle's ell changed through the named view equals, bit for bit,
    one with the columns written by index; and differs from the unchanged run."""
    sc = scenario.paper()
    runs = []
    for how in ("none", "view", "column"):
        s = Simulation(sc, batch=2)
        if how == "view":
            s.params_view("ctl", writable=True)["k1"] = (0.3, 0.2, 0.1)
            s.params_view("prm", writable=True)["ell"][1, 2] = 1.2
        elif how == "column":
            s.ctl[controllers.C_K1 : controllers.C_K1 + 3] = (0.3, 0.2, 0.1)
            s.prm[1, 2, dynamics.P_ELL] = 1.2
        s.reset()
        s.advance(200)
        runs.append((s.x.copy(), s.acc.copy()))
    assert np.array_equal(runs[1][0], runs[2][0]) and np.array_equal(runs[1][1], runs[2][1])
    assert not np.array_equal(runs[0][0], runs[1][0])


def test_pack_needs_every_field_by_name():
    row = PackedRow("r", [("a", 1, "m", "one"), ("b", (2, 3), "s", "block")])
    assert row.width == 7 and row.offset("b") == 1 and row.size("b") == 6
    packed = row.pack({"a": 1.0, "b": np.arange(6.0).reshape(2, 3)})
    assert packed.tolist() == [1.0, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    with pytest.raises(KeyError, match="missing"):
        row.pack({"a": 1.0})
    with pytest.raises(KeyError, match="unknown"):
        row.pack({"a": 1.0, "b": 0.0, "c": 2.0})
    with pytest.raises(ValueError, match="float64"):
        row.view(np.zeros((3, 6)))
    table = row.table().splitlines()
    assert len(table) == 2 + 2 and "| 1-6 | `b` | s | block |" in table


def test_every_row_documents_its_fields():
    for row in PARAM_ROWS.values():
        for c in row.columns:
            assert c.name.isidentifier() and c.meaning and c.unit
        assert len(row.table().splitlines()) == 2 + len(row.columns)
