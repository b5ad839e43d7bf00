"""The paper scenario end to end: golden metrics, Section 5's claims, and the command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from auv_formation_env import scenario as scn
from auv_formation_env.cli import main
from auv_formation_env.controllers import ControllerConfig
from auv_formation_env.estimators import EstimatorConfig
from auv_formation_env.runner import run

PAPER = scn.paper()
GOLDEN = Path(__file__).parent / "golden" / "paper_30s.json"
KEYS = ("iae", "max_sum_abs_error", "max_abs_input", "input_total_variation")


def golden_metrics() -> dict:
    out = {}
    for name, (ck, ek) in {
        "ppc_rsiop": ("ppc", "rsiop"),
        "ppc_oracle": ("ppc", "oracle"),
        "backstepping_delayed": ("backstepping", "delayed"),
    }.items():
        m = run(PAPER, ControllerConfig(kind=ck), EstimatorConfig(kind=ek), horizon=30.0).metrics
        out[name] = {k: m[k] for k in KEYS} | {"funnel_exit_steps": m["funnel_exit_steps"]}
    return out


def test_golden_metrics_of_a_30_s_paper_run():
    """A change that moves results shows here. Regenerate with
    ``python tests/test_paper.py`` and explain the change in the commit."""
    want = json.loads(GOLDEN.read_text())
    got = golden_metrics()
    for run_name, metrics in want.items():
        for key, per_axis in metrics.items():
            # The total variation sums |du| of the differentiator's chattering, so rounding in
            # the last bit (fused multiply-adds or not) moves it by up to ~1e-4; the rest moves
            # by < 1e-10. Any change of the model moves them far more.
            rel = 1e-3 if key == "input_total_variation" else 1e-6
            for ax, v in per_axis.items():
                assert got[run_name][key][ax] == pytest.approx(v, rel=rel, abs=1e-9), (
                    run_name,
                    key,
                    ax,
                )


def test_paper_initial_error_sums_are_table5_maxima_with_true_neighbours():
    m = run(PAPER, estimator=EstimatorConfig(kind="oracle")).metrics
    assert [m["max_sum_abs_error"][a] for a in "xyz"] == pytest.approx([7.43, 6.0, 4.0], abs=1e-9)
    assert m["funnel_exit_steps_total"] == 0


@pytest.fixture(scope="module")
def rsiop_run():
    return run(PAPER)


def test_paper_ppc_rsiop_what_holds(rsiop_run):
    m = rsiop_run.metrics
    lim = np.array(PAPER.actuators[0].u_max)
    assert np.all(np.array(list(m["max_abs_input"].values())) <= lim)
    # measured: 581 exit AUV-steps of 120000 (0.5%), all at start-up or when the oracle's own
    # margin is ~2 cm (t ~ 215 s); steady-state max |e| 0.10, 0.15, 0.08 m
    assert m["funnel_exit_steps_total"] < 0.01 * 4 * m["steps"]
    assert max(m["steady_state_max_abs_error"].values()) < 0.2
    o = run(PAPER, estimator=EstimatorConfig(kind="oracle")).metrics
    for a in "xyz":
        assert m["iae"][a] < 1.5 * o["iae"][a]
    d = run(PAPER, estimator=EstimatorConfig(kind="delayed")).metrics
    for a in "xyz":
        assert m["iae"][a] < 0.5 * d["iae"][a]


@pytest.mark.xfail(
    strict=True,
    reason="does not reproduce under the reading of docs/model.md: PPC+RSIOP leaves the funnel "
    "at start-up (AUV4, x) and near t = 215 s, and the steady-state error exceeds 0.1 m on y; "
    "see the reproduction report",
)
def test_paper_ppc_rsiop_claims_of_section_5(rsiop_run):
    m = rsiop_run.metrics
    assert m["funnel_exit_steps_total"] == 0
    assert all(v < 0.1 for v in m["steady_state_max_abs_error"].values())


@pytest.mark.long
def test_cli_reproduce_writes_metrics_figures_and_report(tmp_path):
    assert main(["reproduce", "--out", str(tmp_path), "--horizon", "20", "--quiet"]) == 0
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert set(doc["runs"]) == {"ppc_rsiop", "ppc_delayed", "ppc_oracle", "backstepping_delayed"}
    r = doc["runs"]["ppc_rsiop"]
    for key in (
        "iae",
        "max_sum_abs_error",
        "settling_time",
        "steady_state_max_abs_error",
        "funnel_exit_steps",
        "max_abs_input",
        "saturated_fraction",
        "prediction_settling_time",
        "input_total_variation",
        "params",
    ):
        assert key in r
    assert r["params"]["horizon"] == 20.0
    assert r["params"]["controller"]["k2"] == [200.0, 200.0, 400.0]
    assert r["params"]["estimator"]["kind"] == "rsiop"
    report = (tmp_path / "report.md").read_text()
    assert "Table 5" in report and "1237.49" in report and "reproduced" in report
    for n in (6, 7, 8, 9, 10, 11, 12):
        assert list(tmp_path.glob(f"fig{n:02d}_*.png")), n


def test_cli_simulate_and_its_errors(tmp_path, capsys):
    path = Path(scn.__file__).parent / "scenarios" / "paper.toml"
    args = ["simulate", "--scenario", str(path), "--controller", "backstepping"]
    args += ["--estimator", "dead-reckoning", "--out", str(tmp_path), "--horizon", "5", "--quiet"]
    assert main(args + ["--no-figures"]) == 0
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["run"]["params"]["controller"]["kind"] == "backstepping"
    aic = ["simulate", "--scenario", "paper", "--order", "4", "--order-selection", "aic"]
    assert main(aic + ["--out", str(tmp_path), "--horizon", "3", "--quiet", "--no-figures"]) == 0
    est = json.loads((tmp_path / "metrics.json").read_text())["run"]["params"]["estimator"]
    assert est["order"] == 4 and est["order_selection"] == "aic"
    assert main(["simulate", "--scenario", "paper", "--order", "9", "--out", str(tmp_path)]) == 2
    assert "order" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nbogus_key = 1\n')
    assert main(["simulate", "--scenario", str(bad), "--out", str(tmp_path), "--quiet"]) == 2
    assert "bogus_key" in capsys.readouterr().err
    assert main(["simulate", "--scenario", "nope.toml", "--out", str(tmp_path)]) == 2
    with pytest.raises(SystemExit):
        main(["simulate", "--scenario", str(path), "--out", str(tmp_path), "--horizon", "-1"])


if __name__ == "__main__":
    GOLDEN.write_text(json.dumps(golden_metrics(), indent=1) + "\n")
    print(f"wrote {GOLDEN}")


def test_metrics_json_keeps_per_link_statistics(tmp_path):
    assert main(["simulate", "--scenario", "paper", "--out", str(tmp_path), "--horizon", "3",
                 "--quiet", "--no-figures"]) == 0  # fmt: skip
    doc = json.loads((tmp_path / "metrics.json").read_text())["run"]
    assert doc["link_names"] == ["2<-1", "3<-1", "4<-2", "4<-3"]
    assert doc["links"]["4<-2"]["sent"] == 301  # sent at t = 0, 0.01, ..., 3.0 s
