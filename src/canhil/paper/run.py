"""``run_paper``: the whole experiment, from the configuration to the files in the output folder."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from canhil.bus.presets import get_preset
from canhil.codec.network import open_network
from canhil.control.design import BusRequirement
from canhil.control.law import default_controller_path
from canhil.ecu.budget import DelayBudget, loop_delay_budget
from canhil.errors import InputError
from canhil.paper import claims as cl
from canhil.paper import figures as fg
from canhil.paper import plants as pl
from canhil.paper import report as rp
from canhil.paper.experiment import (
    READINGS,
    ControllerSet,
    PaperConfig,
    RunResult,
    comparison_laws,
    execute,
    prepare_output,
    task_batches,
)
from canhil.paper.floor import Floor
from canhil.vehicle.manoeuvres import get_manoeuvre


@dataclass
class PaperOutcome:
    config: PaperConfig
    laws: tuple[str, ...]
    results: list[RunResult]
    controllers: dict[str, ControllerSet]
    budgets: dict[str, DelayBudget]  # network → its loop-delay budget
    floors: dict[tuple[str, str], Floor]  # (reading, manoeuvre) → tracking floor
    claims: list[cl.Claim]
    document: dict[str, Any]  # metrics.json
    figures: list[Path]
    wall_s: float
    phase_s: dict[str, float]  # where the time went: runs (with the wheel designs and the floors), figures, report

    @property
    def tau_max(self) -> float:
        """The smallest delay bound any of the controllers was designed for."""
        return min(cf.tau_max for s in self.controllers.values() for cf in s.files.values())

    def warnings(self) -> list[str]:
        out = []
        for net, budget in self.budgets.items():
            text = budget.warning(self.tau_max)
            if text:
                out.append(text)
            observed = self.document["networks"][net]["observed"]["max_s"]
            if observed is not None and budget.bounded and observed > budget.total_s:
                out.append(f"network {net}: measured loop delay {1e3 * observed:.3f} ms exceeds the analytical "
                           f"worst case {1e3 * budget.total_s:.3f} ms")
        return out


def _check(cfg: PaperConfig) -> tuple[dict[str, Any], dict[str, Any], tuple[str, ...]]:
    for reading in cfg.readings:
        if reading not in READINGS:
            raise InputError(f"unknown reading of u1max {reading!r} (known: {', '.join(READINGS)})")
    if not cfg.manoeuvres or not cfg.networks or not cfg.readings:
        raise InputError("nothing to run: give at least one manoeuvre, network and reading")
    if cfg.jobs < 1:
        raise InputError(f"jobs must be at least 1, got {cfg.jobs}")
    for plant in cfg.plants:
        pl.check_plant(plant)
    scenarios = {name: get_manoeuvre(name) for name in cfg.manoeuvres}
    presets = {name: get_preset(name, cfg.presets) for name in cfg.networks}
    laws = cfg.laws if cfg.laws is not None else comparison_laws()
    for law in laws:
        if not default_controller_path(law).is_file():
            raise InputError(f"law {law!r} has no packaged controller file")
    return scenarios, presets, laws


def design_bus(budgets: dict[str, Any]) -> Any:
    """The requirement a design made here must meet: the worst bounded network of the run."""
    bounded = [b for b in budgets.values() if b.bounded]
    worst = max(bounded, key=lambda b: b.total_s) if bounded else None
    return BusRequirement(worst.preset, worst.total_s) if worst else BusRequirement("none", 0.0)


def run_paper(cfg: PaperConfig, *, progress: bool = True) -> PaperOutcome:
    """Run everything, write figures, metrics.json and results.md into ``cfg.out``."""
    from tqdm import tqdm


    started = time.perf_counter()
    scenarios, presets, laws = _check(cfg)
    db, contract = open_network(cfg.network, cfg.dbc, cantools=True)
    budgets = {net: loop_delay_budget(db, contract, p, sensor_period_s=None, controller_period_s=None,
                                      event_triggered=False) for net, p in presets.items()}
    dirs = prepare_output(cfg.out)  # only once every input has been checked
    sets: dict[str, ControllerSet] = {}
    total = len(cfg.manoeuvres) * len(laws) * len(cfg.networks) * len(cfg.readings) * len(cfg.plants)
    with tqdm(total=total, desc="canhil paper", unit="run", file=sys.stderr, disable=None if progress else True,
              monitor_interval=0) as bar:
        def done(result: RunResult) -> None:
            bar.set_postfix_str(result.key.id, refresh=False)
            bar.update()

        floors: dict[tuple[str, ...], Any] = {}
        others = {p.text: p for p in cfg.plants if not p.is_default}
        margins: dict[str, dict[str, Any]] = {text: {} for text in others}

        def other_plants(reading: str) -> None:  # their floors and margins (canhil.paper.plants), runs going
            for text, plant in others.items():
                floors.update(pl.plant_floors(plant, reading, sets[reading], scenarios, floors))
                margins[text][reading] = pl.plant_margins(plant, sets[reading], scenarios[cfg.manoeuvres[0]])

        batches = task_batches(cfg, laws, scenarios, presets, dirs["traces"], sets, design_bus(budgets), floors,
                               other_plants)
        results = execute(batches, min(cfg.jobs, total), done)  # never more processes than runs
        bar.total = len(results)
        bar.refresh()
    plants = [p.text for p in cfg.plants]
    results.sort(key=lambda r: (plants.index(r.key.plant), cfg.readings.index(r.key.reading),
                                cfg.manoeuvres.index(r.key.manoeuvre), laws.index(r.key.law),
                                cfg.networks.index(r.key.network)))
    ran = time.perf_counter()
    measures = {r.key: r.measures for r in results}
    claims = cl.evaluate(measures, sets, cfg.manoeuvres, floors, tuple(plants))
    titles = {name: s.title for name, s in scenarios.items()}
    figures = []
    for plant in cfg.plants:
        base = dirs["figures"] if plant.is_default else dirs["figures"] / pl.folder_name(plant)
        for reading, cset in sets.items():
            folder = base / reading
            folder.mkdir(parents=True, exist_ok=True)
            for man in cfg.manoeuvres:
                floor = floors.get((reading, man) if plant.is_default else (plant.text, reading, man))
                figures += fg.paper_figures(results, man, titles[man], cset, folder, floor, plant.text)
        if not plant.is_default:
            for man in cfg.manoeuvres:
                body = fg.body_figure(results, man, titles[man], plant, cl.DELAYED,
                                      base / f"{man}_roll_load_transfer.png")
                if body is not None:
                    figures.append(body)
    tau = min(cf.tau_max for s in sets.values() for cf in s.files.values())
    figures.append(fg.delay_histograms(results, budgets, tau, dirs["figures"] / "loop_delay_histogram.png"))
    ay = fg.ay_readings(results, sets, cfg.manoeuvres, titles, dirs["figures"] / "ay_readings.png")
    if ay is not None:
        figures.append(ay)
    drawn = time.perf_counter()
    wall = drawn - started
    doc = rp.metrics_document(cfg, laws, sets, presets, budgets, results, claims, wall, floors, margins)
    rp.write_json(doc, cfg.out / "metrics.json")
    (cfg.out / "results.md").write_text(rp.results_markdown(doc, titles, figures, cfg.out), encoding="utf-8")
    phases = {"runs": ran - started, "figures": drawn - ran, "report": time.perf_counter() - drawn}
    return PaperOutcome(cfg, laws, results, sets, budgets, floors, claims, doc, figures, wall, phases)
