"""The paper's claims on a plant the design never saw: ``canhil paper --plant mb`` runs every claim on both plants,
measures the real-loop margin on both the same way, and a run that lost its plant fails its claims by name."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from canhil.cli import main
from canhil.control.law import default_controller_path, load_controller
from canhil.control.realloop import RealLoop
from canhil.paper import claims as cl
from canhil.paper.experiment import RunKey, packaged_controllers
from canhil.paper.plant_margin import numeric_margin
from canhil.vehicle.params import VehicleParams
from canhil.vehicle.plants import ST, parse_plant


@pytest.mark.parametrize("law", ["hinf", "lqr-paper"])
def test_the_numerical_margin_on_the_single_track_plant_is_the_analytical_one(law: str) -> None:
    """The numerical linearisation of the running code (plant object, PiLaw, inner loop) against the analytical
    real-loop model at λ = 0: the method the multi-body plant's margin is measured by, checked where an
    independent answer exists."""
    cf = load_controller(default_controller_path(law))
    analytical = RealLoop.from_file(cf.vehicle, cf.inner, cf.K).margin(0.0)
    numerical = numeric_margin(cf, ST, VehicleParams.from_dict(cf.vehicle))
    assert numerical["loop_delay_margin_s"] == pytest.approx(analytical["loop_delay_margin_s"], rel=2e-3)
    assert numerical["crossover_hz"] == pytest.approx(analytical["crossover_hz"], rel=2e-3)


def test_on_the_multibody_plant_the_margin_is_measured_at_straight_running() -> None:
    cf = load_controller(default_controller_path("lqr-paper"))
    vehicle = VehicleParams.from_dict(cf.vehicle)
    mb = numeric_margin(cf, parse_plant("mb"), vehicle)
    st = numeric_margin(cf, ST, vehicle)
    assert mb["operating_point"]["vx_m_s"] == pytest.approx(vehicle.vx, abs=1e-3)
    assert mb["spectral_radius_at_0"] < 1.0
    # the paper's car in MB form has the single-track car's linear dynamics at straight running: the two loops'
    # margins are close, but not the same number (the body, the unsprung masses and the wheels are in MB's loop)
    assert mb["loop_delay_margin_s"] == pytest.approx(st["loop_delay_margin_s"], rel=0.05)
    assert mb["loop_delay_margin_s"] != st["loop_delay_margin_s"]


def test_a_run_whose_plant_left_its_valid_range_fails_the_claims_and_names_it() -> None:
    cset = packaged_controllers(("hinf",))
    calm = {"max_abs_fyf_n": 500.0, "max_abs_fyf_demand_n": 500.0, "u_max_n": 1125.0, "fyf_hf_rms_n": 1.0,
            "fyf_hf_peak_hz": 4.0, "rms_yaw_error_deg_s": 0.5, "peak_yaw_error_deg_s": 1.0,
            "peak_yaw_ref_deg_s": 6.0, "max_abs_ay_m_s2": 1.4, "loop_delay_s": {"max_s": 0.016}}
    lost = {**calm, "plant_event": {"t_s": 2.5, "what": "wheel lift-off (left front tyre load no longer positive)"}}
    measures = {RunKey("slc", "hinf", "loaded", "axle"): calm,
                RunKey("slc", "hinf", "loaded", "axle", "mb:paper"): lost}
    claims = {(c.id, c.plant): c for c in cl.evaluate(measures, {"axle": cset}, ("slc",), plants=("st", "mb:paper"))}
    assert claims[("c1-within-limit", "st")].verdict == cl.REPRODUCED
    on_mb = claims[("c1-within-limit", "mb:paper")]
    assert on_mb.verdict == cl.NOT_REPRODUCED and "wheel lift-off" in on_mb.evidence and "2.500 s" in on_mb.evidence


@pytest.fixture(scope="module")
def both(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("paper-mb")
    assert main(["paper", "--out", str(out), "--scenario", "slc", "--law", "hinf", "--law", "lqr-paper",
                 "--bus", "loaded", "--reading", "axle", "--plant", "mb", "--jobs", "1", "--json"]) == 0
    return out


def test_paper_with_the_multibody_plant_judges_every_claim_on_both_plants(both: Path) -> None:
    doc = json.loads((both / "metrics.json").read_text())
    assert doc["config"]["plants"] == ["st", "mb:paper"]
    ids = {(c["id"], c["plant"]) for c in doc["claims"]}
    assert {i for i, _ in ids} == {spec.id for spec in cl.CLAIMS}
    assert all((i, "mb:paper") in ids for i, _ in ids)
    runs = {(r["law"], r["plant"]): r for r in doc["runs"]}
    assert set(runs) == {(law, plant) for law in ("hinf", "lqr-paper") for plant in ("st", "mb:paper")}
    body = runs[("hinf", "mb:paper")]["metrics"]["body"]
    assert body["vx_max_m_s"] - body["vx_min_m_s"] > 0.01 and body["peak_roll_deg"] > 0.5
    margins = doc["plants"]["mb:paper"]["real_loop"]["axle"]
    assert set(margins) == {"hinf", "lqr-paper"}
    assert all(m["plant"]["loop_delay_margin_s"] > 0 for m in margins.values())
    text = (both / "results.md").read_text()
    assert "## On a plant the design never saw: mb:paper" in text and "| single track | mb:paper |" in text
    assert "eaten by the mismatch" in text and "Holding on the single-track plant and failing on mb:paper" in text
    for path in ("figures/axle/fig05_slc_vx.png", "figures/mb-paper/axle/fig05_slc_vx.png",
                 "figures/mb-paper/slc_roll_load_transfer.png"):
        assert (both / path).stat().st_size > 10_000
    assert (both / "traces" / "slc_hinf_loaded_axle_mb-paper.log").is_file()


def test_paper_refuses_an_unknown_plant_in_one_line(tmp_path: Path, capsys) -> None:
    assert main(["paper", "--quick", "--out", str(tmp_path), "--plant", "mb:nope"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unknown MB vehicle set 'nope'" in err
    assert not list(tmp_path.iterdir())  # nothing written before the inputs were checked


def test_vx_is_constant_on_the_single_track_plant_only(both: Path) -> None:
    doc = json.loads((both / "metrics.json").read_text())
    st = [r for r in doc["runs"] if r["plant"] == "st"]
    assert all("body" not in r["metrics"] for r in st)  # nothing of MB's is reported for the single-track runs
    assert np.isfinite([r["metrics"]["rms_yaw_error_deg_s"] for r in doc["runs"]]).all()
