"""The paper's claims asserted on fresh runs over the loaded network (a subset of the matrix, not stored numbers)."""

from __future__ import annotations

from pathlib import Path

import pytest

from canhil.ecu.presets import get_preset
from canhil.paper import claims as cl
from canhil.paper.experiment import IMPROVED, PaperConfig, build_tasks, comparison_laws, packaged_controllers, run_one
from canhil.vehicle.manoeuvres import get_manoeuvre

MANOEUVRES = ("slc", "dlc")


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory):
    laws = tuple(law for law in ("hinf", "lqr-paper", IMPROVED) if law in comparison_laws())
    out = tmp_path_factory.mktemp("paper")
    cfg = PaperConfig(out=out, manoeuvres=MANOEUVRES, laws=laws, networks=("loaded",), readings=("axle",))
    cset = packaged_controllers(laws)
    tasks = build_tasks(cfg, cset, {m: get_manoeuvre(m) for m in MANOEUVRES}, {"loaded": get_preset("loaded")}, out)
    results = {t.key: run_one(t) for t in tasks}
    claims = {c.id: c for c in cl.evaluate({k: r.measures for k, r in results.items()}, {"axle": cset},
                                           MANOEUVRES)}
    return {(k.manoeuvre, k.law): r.measures for k, r in results.items()}, claims, out


@pytest.mark.parametrize("man", MANOEUVRES)
def test_controller_1_stays_within_the_limit_and_calm(runs, man: str) -> None:
    m = runs[0][(man, "hinf")]
    assert m["max_abs_fyf_n"] <= m["u_max_n"]
    assert m["fyf_hf_rms_n"] < cl.OSCILLATION_FRACTION * m["u_max_n"]


@pytest.mark.parametrize("man", MANOEUVRES)
def test_paper_tuned_lqr_oscillates_after_steering(runs, man: str) -> None:
    calm, wild = runs[0][(man, "hinf")], runs[0][(man, "lqr-paper")]
    assert wild["fyf_hf_rms_n"] > cl.OSCILLATION_FRACTION * wild["u_max_n"]
    assert wild["fyf_hf_rms_n"] > 20 * calm["fyf_hf_rms_n"]
    assert wild["time_at_saturation_s"] > calm["time_at_saturation_s"]


def test_claim_verdicts_follow_the_numbers(runs) -> None:
    claims = runs[1]
    assert claims["c1-within-limit"].verdict == cl.REPRODUCED
    assert claims["c1-no-oscillation"].verdict == cl.REPRODUCED
    assert claims["c2-oscillates"].verdict == cl.REPRODUCED
    assert claims["bryson-no-oscillation"].verdict == cl.NOT_RUN  # not in this subset
    assert "slc" in claims["c1-within-limit"].evidence and "dlc" in claims["c1-within-limit"].evidence


def test_improved_design_meets_its_targets(runs) -> None:
    if (MANOEUVRES[0], IMPROVED) not in runs[0]:
        pytest.skip(f"no packaged {IMPROVED} controller")
    claims = runs[1]
    for man in MANOEUVRES:
        base, new = runs[0][(man, "hinf")], runs[0][(man, IMPROVED)]
        assert new["rms_yaw_error_deg_s"] <= cl.RMS_RATIO_TARGET * base["rms_yaw_error_deg_s"]
        assert new["max_abs_fyf_n"] <= new["u_max_n"]
    assert claims["improved-halves-rms"].verdict == cl.TARGET_MET
    assert claims["improved-delay-margin"].verdict == cl.TARGET_MET
    assert claims["improved-within-limit"].verdict == cl.TARGET_MET


def test_every_run_left_a_trace_that_agrees_with_the_ecu(runs) -> None:
    measures, _, out = runs
    for m in measures.values():
        assert m["loop_delay_trace"]["agrees"], m["loop_delay_trace"]
    assert len(list(Path(out).glob("*.log"))) == len(measures)
