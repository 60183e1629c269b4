"""Run a study's points on a Dask cluster, keep every finished row on disk, and reuse them on ``--resume``.

Each point is a task keyed by its inputs (``point-<hash>``), each distinct synthesis a task keyed by its own
(``design-<hash>``) that the points needing it wait for; designs are cached on disk too. Tasks are pure, so a
worker that dies takes nothing with it: the scheduler runs its tasks again elsewhere. Rows are written by the
client as they arrive (``points/<key>.json``); a task that fails for good is recorded as a row with its error.

A row depends on more than its point: on the study's run length, its base bus preset (every field of it), the
DBC's content and the canhil release that computed it (its code, packaged controllers and syntheses). These
are the study's inputs (:meth:`Settings.inputs`): each point's key covers them, and ``study.json`` records them
when a study starts. A ``--resume`` whose inputs differ from the folder's is refused, naming what differs:
resuming is meant to finish the same study, so a changed input is a mistake to point out, not a reason to
recompute the whole study in a folder that would then hold two.
"""

from __future__ import annotations

import functools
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

import canhil
from canhil.errors import FileAccessError, InputError
from canhil.study.space import INPUTS, point_key
from canhil.study.tasks import METRICS, design_task, run_task
from canhil.vehicle.manoeuvres import get_manoeuvre

STUDY_COLUMNS = ("duration_s", "base_preset", "dbc_sha256")  # what a row records of the study's inputs
COLUMNS = ("index", "key", *INPUTS, *STUDY_COLUMNS, *METRICS, "error")
MANIFEST = "study.json"


@dataclass
class Settings:
    """What every point of a study shares."""

    base_preset: dict[str, Any]  # the bus preset the points vary (BusPreset fields)
    dbc: str
    duration_s: float | None = None
    network: str | None = None  # the network map's file (None: the packaged map)

    @functools.cached_property
    def dbc_sha256(self) -> str:
        try:
            return hashlib.sha256(Path(self.dbc).read_bytes()).hexdigest()
        except OSError as exc:
            raise FileAccessError(f"cannot read DBC file {self.dbc}: {exc.strerror or exc}") from None

    @functools.cached_property
    def network_sha256(self) -> str | None:
        """The network map's digest (None: the packaged map, which the DBC's digest and the version cover)."""
        if self.network is None:
            return None
        try:
            return hashlib.sha256(Path(self.network).read_bytes()).hexdigest()
        except OSError as exc:
            raise FileAccessError(f"cannot read network map {self.network}: {exc.strerror or exc}") from None

    def inputs(self) -> dict[str, Any]:
        """Everything besides its point that a row depends on (recorded in ``study.json`` and summary.json)."""
        return {"duration_s": self.duration_s, "base_preset": self.base_preset, "dbc": self.dbc,
                "dbc_sha256": self.dbc_sha256, "network": self.network, "network_sha256": self.network_sha256,
                "canhil_version": canhil.__version__}

    def key_inputs(self) -> dict[str, Any]:
        """:meth:`inputs` without the files' paths: the same content anywhere is the same study."""
        return {k: v for k, v in self.inputs().items() if k not in ("dbc", "network")}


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
    """A synthesis depends on the law, τ̄ and the code that solves it."""
    return hashlib.sha256(json.dumps([law, tau_s, canhil.__version__]).encode()).hexdigest()[:20]


def _preset_difference(was: Any, now: dict[str, Any]) -> str:
    if not isinstance(was, dict) or was.get("name") != now.get("name"):
        return f"--bus {was.get('name') if isinstance(was, dict) else was!r}, not {now.get('name')!r}"
    fields = [f"{k} {was.get(k)!r}, not {now.get(k)!r}" for k in sorted(set(was) | set(now))
              if was.get(k) != now.get(k)]
    return f"base preset {now['name']!r} with {', '.join(fields)}"


_DIFFERENCES: dict[str, Callable[[Any, Any], str]] = {  # a study input: how a difference in it is said
    "duration_s": lambda was, now: f"--duration {_duration(was)}, not {_duration(now)}",
    "base_preset": _preset_difference,
    "dbc_sha256": lambda was, now: f"a DBC of other content (sha256 {str(was)[:12]}..., not {now[:12]}...)",
    "network_sha256": lambda was, now: "another network map" if was and now else
    f"network map {'given' if was else 'packaged'}, not {'given' if now else 'packaged'}",
    "canhil_version": lambda was, now: f"canhil {was}, not {now}",
}


def _duration(value: Any) -> str:
    return "unset (each manoeuvre's)" if value is None else f"{value:g} s"


def check_start(out: Path, settings: Settings, *, resume: bool) -> None:
    """Before any work: the DBC can be read (its digest is an input), and a ``resume`` in ``out`` is of the same
    study; a study recorded there with other inputs is refused, in one line naming them."""
    now = json.loads(json.dumps(settings.key_inputs()))  # as recorded: tuples become lists
    recorded = _read_json(out / MANIFEST) if resume else None
    if not isinstance(recorded, dict):
        return  # nothing to resume, or nothing recorded: the rows' keys still hold every input
    differ = [say(recorded.get(name), now[name]) for name, say in _DIFFERENCES.items()
              if recorded.get(name) != now[name]]
    if differ:
        raise InputError(f"--resume: the study in {out} was run with {'; '.join(differ)} "
                         "(resume with the same inputs, or use another --out)")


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
    check_start(out, settings, resume=resume)
    study = settings.key_inputs()
    _write_json(out / MANIFEST, settings.inputs())
    keys = [point_key(p, study) for p in points]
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
            row = {"key": key, **todo[key], **_recorded(todo[key], settings), **row}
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


def _recorded(point: dict[str, Any], settings: Settings) -> dict[str, Any]:
    """What a row records of the study's inputs: the run's length, the base preset's name, the DBC's digest."""
    duration = settings.duration_s if settings.duration_s is not None else get_manoeuvre(point["manoeuvre"]).duration
    return {"duration_s": duration, "base_preset": settings.base_preset.get("name"),
            "dbc_sha256": settings.dbc_sha256}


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
