"""Run a study's points on a Dask cluster, keep every finished row on disk, and reuse them on ``--resume``.

Each point is a task keyed by its inputs (``point-<hash>``), each distinct synthesis a task keyed by its own
(``design-<hash>``) that the points needing it wait for; designs are cached on disk too. Tasks are pure, so a
worker that dies takes nothing with it: the scheduler runs its tasks again elsewhere. Rows are written by the
client as they arrive (``points/<key>.json``); a task that fails for good is recorded as a row with its error.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from canhil.errors import FileAccessError
from canhil.study.space import INPUTS, point_key
from canhil.study.tasks import METRICS, design_task, run_task

COLUMNS = ("index", "key", *INPUTS, *METRICS, "error")


@dataclass
class Settings:
    """What every point of a study shares."""

    base_preset: dict[str, Any]  # the bus preset the points vary (BusPreset fields)
    dbc: str
    duration_s: float | None = None
    network: str | None = None  # the network map's file (None: the packaged map)


@dataclass
class StudyOutcome:
    rows: list[dict[str, Any]]  # in point order
    computed: int
    reused: int
    failed: int
    designs: int  # syntheses run (not from the cache)
    wall_s: float


def _write_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(obj, allow_nan=True), encoding="utf-8")
        tmp.replace(path)
    except OSError as exc:
        raise FileAccessError(f"cannot write {path}: {exc.strerror or exc}") from None


def _read_json(path: Path) -> Any | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # missing or half-written: computed again


def design_key(law: str, tau_s: float) -> str:
    return hashlib.sha256(json.dumps([law, tau_s]).encode()).hexdigest()[:20]


def run_study(points: list[dict[str, Any]], client: Any, settings: Settings, out: Path, *, resume: bool = False,
              progress: bool = True, on_row: Callable[[dict[str, Any]], None] | None = None) -> StudyOutcome:
    """Every point's row, from the cache (``resume``) or computed on ``client``'s cluster."""
    from distributed import as_completed
    from tqdm import tqdm

    started = time.perf_counter()
    store, designs_dir = out / "points", out / "designs"
    try:
        store.mkdir(parents=True, exist_ok=True)
        designs_dir.mkdir(exist_ok=True)
    except OSError as exc:
        raise FileAccessError(f"cannot write the study folder {out}: {exc.strerror or exc}") from None
    keys = [point_key(p) for p in points]
    rows: dict[str, dict[str, Any]] = {}
    if resume:
        for key in dict.fromkeys(keys):
            row = _read_json(store / f"{key}.json")
            if row is not None:
                rows[key] = row
    reused = len(rows)
    todo = {key: p for key, p in zip(keys, points) if key not in rows}
    designs: dict[str, Any] = {}
    futures = {}
    for key, p in todo.items():
        design = None
        if p["tau_s"] is not None:
            dkey = design_key(p["law"], p["tau_s"])
            if dkey not in designs:
                cached = _read_json(designs_dir / f"{dkey}.json")
                designs[dkey] = cached if cached is not None else client.submit(
                    design_task, p["law"], p["tau_s"], key=f"design-{dkey}", pure=False)
            design = designs[dkey]
        futures[client.submit(run_task, p, design, settings.base_preset, settings.dbc, settings.duration_s,
                              settings.network, key=f"point-{key}", pure=False)] = key
    fresh_designs = {f.key: f for f in designs.values() if hasattr(f, "key")}
    with tqdm(total=len(points), initial=reused, desc="canhil sweep", unit="run", file=sys.stderr,
              disable=None if progress else True, monitor_interval=0) as bar:
        for future in as_completed(list(futures)):
            key = futures[future]
            try:
                row = future.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the point is recorded, the study goes on
                row = {**{m: math.nan for m in METRICS}, "error": f"{type(exc).__name__}: {exc}"}
            row = {"key": key, **todo[key], **row}
            rows[key] = row
            _write_json(store / f"{key}.json", row)
            if on_row is not None:
                on_row(row)
            bar.update()
            future.release()
    for dkey, f in ((k.removeprefix("design-"), f) for k, f in fresh_designs.items()):
        result = f.result()
        if result["controller"] is not None:  # an infeasible design is cheap to find again; keep only designs
            _write_json(designs_dir / f"{dkey}.json", result)
    ordered = [{"index": i, **rows[key]} for i, key in enumerate(keys)]
    failed = sum(bool(r["error"]) for r in ordered)
    return StudyOutcome(ordered, len(futures), reused, failed, len(fresh_designs), time.perf_counter() - started)


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)  # shortest text that reads back as the same float: rows compare bit for bit
    return str(value)


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    import csv

    try:
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(COLUMNS)
            for row in rows:
                w.writerow([_cell(row.get(c)) for c in COLUMNS])
    except OSError as exc:
        raise FileAccessError(f"cannot write {path}: {exc.strerror or exc}") from None
