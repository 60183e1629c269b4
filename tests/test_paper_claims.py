"""The paper's claims asserted on fresh runs over the loaded network (a subset of the matrix, not stored numbers)."""

from __future__ import annotations

from pathlib import Path

import pytest

from canhil.bus.presets import get_preset
from canhil.cli.synth import bus_requirement
from canhil.control.measures import OSCILLATION_FRACTION
from canhil.control.realloop import RealLoop, verify_real_loop
from canhil.paper import claims as cl
from canhil.paper.experiment import IMPROVED, PaperConfig, build_tasks, packaged_controllers, run_one
from canhil.paper.floor import tracking_floor
from canhil.vehicle.manoeuvres import get_manoeuvre

MANOEUVRES = ("slc", "dlc")


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory):
    laws = ("hinf", "lqr-paper", IMPROVED)
    out = tmp_path_factory.mktemp("paper")
    cfg = PaperConfig(out=out, manoeuvres=MANOEUVRES, laws=laws, networks=("loaded",), readings=("axle",))
    cset = packaged_controllers(laws)
    tasks = build_tasks(cfg, cset, {m: get_manoeuvre(m) for m in MANOEUVRES}, {"loaded": get_preset("loaded")}, out)
    results = {t.key: run_one(t) for t in tasks}
    floors = {("axle", m): tracking_floor(get_manoeuvre(m), cset.params) for m in MANOEUVRES}
    claims = {c.id: c for c in cl.evaluate({k: r.measures for k, r in results.items()}, {"axle": cset},
                                           MANOEUVRES, floors)}
    return {(k.manoeuvre, k.law): r.measures for k, r in results.items()}, claims, out


@pytest.mark.parametrize("man", MANOEUVRES)
def test_controller_1_stays_within_the_limit_and_calm(runs, man: str) -> None:
    m = runs[0][(man, "hinf")]
    assert m["max_abs_fyf_n"] <= m["u_max_n"]
    assert m["fyf_hf_rms_n"] < OSCILLATION_FRACTION * m["u_max_n"]


@pytest.mark.parametrize("man", MANOEUVRES)
def test_paper_tuned_lqr_oscillates_after_steering(runs, man: str) -> None:
    calm, wild = runs[0][(man, "hinf")], runs[0][(man, "lqr-paper")]
    assert wild["fyf_hf_rms_n"] > OSCILLATION_FRACTION * wild["u_max_n"]
    assert wild["fyf_hf_rms_n"] > 20 * calm["fyf_hf_rms_n"]
    assert wild["time_at_saturation_s"] > calm["time_at_saturation_s"]


def test_claim_verdicts_follow_the_numbers(runs) -> None:
    claims = runs[1]
    assert claims["c1-within-limit"].verdict == cl.REPRODUCED
    assert claims["c1-no-oscillation"].verdict == cl.REPRODUCED
    assert claims["c2-oscillates"].verdict == cl.REPRODUCED
    assert claims["bryson-no-oscillation"].verdict == cl.NOT_RUN  # not in this subset
    assert "slc" in claims["c1-within-limit"].evidence and "dlc" in claims["c1-within-limit"].evidence


def _real_loop_margin(cf) -> float:
    """Recomputed from the file's gains (not read from its verification)."""
    return verify_real_loop(RealLoop.from_file(cf.vehicle, cf.inner, cf.K), n_lambda=3)["loop_delay_margin_s"]


def test_tracking_design_meets_its_targets_on_loaded(runs) -> None:
    measures, claims, _ = runs
    cset = packaged_controllers((IMPROVED, "lqr-paper"))
    floor = tracking_floor(get_manoeuvre("slc"), cset.params)
    for man in MANOEUVRES:
        m = measures[(man, IMPROVED)]
        assert m["peak_yaw_error_deg_s"] <= cl.TRACKING_FRACTION * m["peak_yaw_ref_deg_s"]
        assert m["max_abs_fyf_demand_n"] <= m["u_max_n"] + 1e-6
        assert m["fyf_hf_rms_n"] < OSCILLATION_FRACTION * m["u_max_n"]
    assert measures[("slc", IMPROVED)]["rms_yaw_error_deg_s"] <= cl.FLOOR_RATIO_TARGET * floor.rms_deg_s
    # the real-loop margin covers the loaded bus's worst case plus half a period; the paper's LQR does not
    budget = bus_requirement("loaded")
    assert _real_loop_margin(cset.files[IMPROVED]) >= budget.required_s(0.01)
    assert _real_loop_margin(cset.files["lqr-paper"]) < budget.required_s(0.01)
    for cid in ("tracking-close", "tracking-near-floor", "tracking-real-margin", "tracking-demand-within-limit",
                "tracking-no-oscillation"):
        assert claims[cid].verdict == cl.TARGET_MET, claims[cid]


def test_paper_lqr_rings_where_the_real_loop_model_says(runs) -> None:
    # The ±u_max clamp acts as a gain below 1 without phase: the loop settles where the scaled gain is
    # marginal at the measured loop delay. That frequency is the measured one (slc: the rate limit stays out).
    m = runs[0][("slc", "lqr-paper")]
    assert m["ringing_prediction"] is not None
    assert m["fyf_hf_peak_hz"] == pytest.approx(m["ringing_prediction"]["frequency_hz"], rel=0.10)


def test_floor_matches_the_physics(runs) -> None:
    # No controller can beat the floor, and a tracking law with delays stays above it.
    params = packaged_controllers(("hinf",)).params
    for man in MANOEUVRES:
        floor = tracking_floor(get_manoeuvre(man), params)
        assert 0 < floor.rms_deg_s <= floor.peak_deg_s
        for law in ("hinf", "lqr-paper", IMPROVED):
            assert runs[0][(man, law)]["rms_yaw_error_deg_s"] >= floor.rms_deg_s
            assert runs[0][(man, law)]["peak_yaw_error_deg_s"] >= floor.peak_deg_s


def test_every_run_left_a_trace_that_agrees_with_the_ecu(runs) -> None:
    measures, _, out = runs
    for m in measures.values():
        assert m["loop_delay_trace"]["agrees"], m["loop_delay_trace"]
    assert len(list(Path(out).glob("*.log"))) == len(measures)
