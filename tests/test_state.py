"""The simulation's state groups (auv_formation_env.state): named once, documented, reset."""

from __future__ import annotations

import re
from dataclasses import fields

import numpy as np
import pytest

from auv_formation_env import kernel, layout
from auv_formation_env.core import Simulation
from auv_formation_env.scenario import builtin
from auv_formation_env.state import GROUPS


def _table(cls) -> dict[str, str]:
    return dict(re.findall(r"^\s*\| `(\w+)` \| `(\([^`]*\))` \|", cls.__doc__, flags=re.M))


@pytest.fixture(scope="module")
def sim():
    return Simulation(builtin("paper"), batch=2)


@pytest.mark.parametrize("name", list(GROUPS))
def test_each_group_documents_its_arrays_with_their_shapes(sim, name):
    cls = GROUPS[name]
    table = _table(cls)
    assert tuple(table) == cls.names(), f"{cls.__name__}'s table is not its fields, in order"
    sizes = {
        "B": sim.n_b, "N": sim.n_auv, "L": sim.n_links, "E": sim.n_edges,
        "Q": sim.queue_size, "R": sim.history_size, "P": sim.estimator.order,
    }  # fmt: skip
    group = sim.state_groups[name]
    for f in fields(cls):
        dims = [d.strip() for d in table[f.name].strip("()").split(",") if d.strip()]
        want = tuple(sizes[d] if d in sizes else getattr(layout, d, None) or int(d) for d in dims)
        arr = getattr(group, f.name)
        assert arr.shape == want, f.name
        assert arr.dtype == f.metadata["dtype"], f.name
        assert getattr(sim, f.name) is arr, f"Simulation.{f.name} is not the group's array"
    assert kernel.KERNEL_GROUPS[name] == cls.names()


def test_the_simulation_docstring_names_every_kernel_array():
    doc = Simulation.__doc__
    for group, names in kernel.KERNEL_GROUPS.items():
        if group in ("run", "rec"):  # the call's settings and Records (documented there)
            continue
        for name in names:
            assert re.search(rf"\b{name}\b", doc), f"Simulation's docstring lacks {name}"


def test_a_reset_restores_every_array_of_a_fresh_simulation():
    """Run, scribble over the state, reset: every state array is bit for bit a new
    simulation's (so the reset values in the groups' metadata are complete)."""
    sc = builtin("paper")
    used = Simulation(sc, batch=2, seeds=[3, 4])
    used.advance(150)
    for group in used.state_groups.values():
        for name in group.names():
            arr = getattr(group, name)
            arr[...] = 7 if arr.dtype.kind == "i" else np.pi
    used.reset(seeds=[3, 4])
    fresh = Simulation(sc, batch=2, seeds=[3, 4])
    for gname, group in used.state_groups.items():
        for name in group.names():
            a, b = getattr(group, name), getattr(fresh.state_groups[gname], name)
            np.testing.assert_array_equal(a, b, err_msg=f"{gname}.{name}")
    used.advance(50)
    fresh.advance(50)
    assert used.x.tobytes() == fresh.x.tobytes()


def test_a_partial_reset_leaves_the_other_formations():
    sc = builtin("paper")
    sim = Simulation(sc, batch=2)
    sim.advance(100)
    keep = {n: getattr(sim, n)[1].copy() for g in sim.state_groups.values() for n in g.names()}
    sim.reset(seeds=[0], only=[0])
    for name, before in keep.items():
        np.testing.assert_array_equal(getattr(sim, name)[1], before, err_msg=name)
