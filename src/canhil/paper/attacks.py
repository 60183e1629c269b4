"""What the attacks do to the closed loop, with E2E only and with E2E + SecOC, and what SecOC costs in bus time.

Each attack runs in virtual time on the whole loop (both ECUs, the emulated bus, the plant) next to the same run
without it, so what it *caused* is the difference. Measured per attack × defence:

- ``used``: attacker frames the vehicle used as commands (the engine knows who really sent each frame);
- ``peak_dev_deg_s``: peak |r − r_d| from the attack's start to 1 s after its end, and ``caused_deg_s``: that
  minus the same peak without the attack;
- ``fallback_after_s``: from the attack's start until the vehicle fell back to the driver's steering (None: it
  never did), and ``resumed_after_s``: from the attack's end until the controller steered again;
- ``loop_delay_added_s``: the worst loop delay of the real controller's commands, minus that without attack;
- ``bus_offs``: how often the controller went bus-off.

SecOC's cost comes from the frame-bit tools and the response-time analysis: the command's worst-case length
classical (8 bytes) and secured (CAN FD, 12 bytes), and the worst-case loop delay with and without it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canhil.bus.canfd import duration, worst_phase_bits
from canhil.bus.frame import worst_bits_for
from canhil.bus.presets import BusPreset
from canhil.codec.dbc import default_dbc_path, load_database
from canhil.codec.messages import Contract
from canhil.ecu.budget import loop_delay_budget
from canhil.ecu.runner import ControllerSpec, SimResult, VehicleSpec, secured_length, simulate
from canhil.secure.attacks import ATTACKER, CONTROLLER, AttackSpec
from canhil.secure.keys import KEY_BYTES, Key, KeyFile
from canhil.secure.secoc import PROFILE_1

if TYPE_CHECKING:
    from cantools.database import Database

DEFAULT_ATTACKS = ("injection:2-3", "replay:2-3", "flood:2-3", "busoff:2-3")
DEFENCES = ("E2E", "E2E+SecOC")
SETTLE_S = 1.0
RAD2DEG = 57.29577951308232


@dataclass(frozen=True)
class Outcome:
    bus: str
    attack: str
    defence: str
    sent: int
    used: int
    rejected: dict[str, int]
    peak_dev_deg_s: float
    caused_deg_s: float
    fallback_after_s: float | None
    resumed_after_s: float | None
    loop_delay_max_s: float | None
    loop_delay_added_s: float | None
    command_response_max_s: float | None
    bus_offs: int

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class SecOCCost:
    bus: str
    bitrate: int
    data_bitrate: int | None
    mac_bits: int
    freshness_bits: int
    classic_worst_bits: int
    secured_worst_bits: tuple[int, int]  # (arbitration phase, data phase)
    classic_worst_s: float
    secured_worst_s: float
    loop_delay_worst_s: float
    loop_delay_worst_secoc_s: float

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def secoc_cost(preset: BusPreset, db: Database, contract: Contract, *,
               controller_period_s: float | None = None) -> SecOCCost:
    """SecOC's price on one bus: frame length and worst-case loop delay, classical vs secured command."""
    cmd = contract.command
    n = secured_length(contract)
    secured = worst_phase_bits(cmd.extended, n)
    classic = worst_bits_for(cmd.extended, cmd.length)
    common = {"sensor_period_s": None, "controller_period_s": controller_period_s, "event_triggered": False}
    plain = loop_delay_budget(db, contract, preset, **common)
    secure = loop_delay_budget(db, contract, preset, secured_bytes=n, **common)
    return SecOCCost(
        bus=preset.name, bitrate=preset.bitrate, data_bitrate=preset.data_bitrate, mac_bits=PROFILE_1.mac_bits,
        freshness_bits=PROFILE_1.fv_bits, classic_worst_bits=classic, secured_worst_bits=secured,
        classic_worst_s=classic / preset.bitrate,
        secured_worst_s=float(duration(secured, preset.bitrate, preset.data_bitrate)) / preset.bitrate,
        loop_delay_worst_s=plain.total_s, loop_delay_worst_secoc_s=secure.total_s)


def run_attacks(vehicle: VehicleSpec, controller: ControllerSpec, attacks: list[AttackSpec], *,
                key_file: KeyFile | None = None, dbc: str | Path | None = None) -> list[Outcome]:
    """Every attack under both defences on ``vehicle.preset``, each against its own attack-free run; without
    ``key_file`` SecOC runs with a fresh random key, made for this report and kept in memory only."""
    if key_file is None:
        key_file = KeyFile(Path("(a fresh random key)"), {"LCC_Command": Key(os.urandom(KEY_BYTES))})
    outcomes = []
    for defence in DEFENCES:
        key = key_file if defence == "E2E+SecOC" else None
        veh = vehicle.replace(record=True, secoc=key, attacks=())
        ctl = controller.replace(secoc=key)
        base = simulate(veh, ctl, dbc=dbc)
        for attack in attacks:
            hit = simulate(veh.replace(attacks=(attack,)), ctl, dbc=dbc)
            outcomes.append(_outcome(vehicle.preset.name, attack, defence, hit, base))
    return outcomes


def _outcome(bus: str, attack: AttackSpec, defence: str, hit: SimResult, base: SimResult) -> Outcome:
    s, b = hit.summary, base.summary
    lo, hi = attack.start_s, attack.end_s + SETTLE_S
    peak, peak_base = _peak_deviation(hit.series, lo, hi), _peak_deviation(base.series, lo, hi)
    fallback, resumed = _fallback(hit.series, attack.start_s, attack.end_s)
    delay, delay_base = s["loop_delay_s"].get("max_s"), b["loop_delay_s"].get("max_s")
    secoc = s.get("secoc", {}).get("rejected", {})
    e2e = s.get("e2e_errors", {}).get("received_by_vehicle", {})
    rejected = {**{f"secoc_{k}": v for k, v in secoc.items() if v},
                **{f"e2e_{k}": v for kinds in e2e.values() for k, v in kinds.items()}}
    command = s.get("response_s", {}).get("LCC_Command", {})
    return Outcome(
        bus=bus, attack=attack.label(), defence=defence,
        sent=sum(a["frames_sent"] for a in s.get("attacks", [])) or s.get("error_frames", 0),
        used=s.get("commands_used_by_sender", {}).get(ATTACKER, 0), rejected=rejected,
        peak_dev_deg_s=peak, caused_deg_s=peak - peak_base, fallback_after_s=fallback, resumed_after_s=resumed,
        loop_delay_max_s=delay,
        loop_delay_added_s=None if delay is None or delay_base is None else delay - delay_base,
        command_response_max_s=command.get("max_s"), bus_offs=s.get("bus_off_events", {}).get(CONTROLLER, 0))


def _peak_deviation(series: dict[str, list[float]], lo: float, hi: float) -> float:
    pairs = zip(series["t"], series["r"], series["r_ref"])
    return max((abs(r - rd) * RAD2DEG for t, r, rd in pairs if lo <= t <= hi), default=0.0)


def _fallback(series: dict[str, list[float]], start: float, end: float) -> tuple[float | None, float | None]:
    """(start → first fall-back after it, end → first return to control after that fall-back), in seconds."""
    fell = back = None
    previous = None
    for t, on in zip(series["t"], series["controlled"]):
        if previous is not None and t >= start:
            if fell is None and previous and not on:
                fell = t
            elif fell is not None and back is None and on and not previous:
                back = t
        previous = on
    return (None if fell is None else fell - start, None if back is None else max(0.0, back - end))


def attack_report(vehicle: VehicleSpec, controller: ControllerSpec, presets: list[BusPreset],
                  attacks: list[AttackSpec], *, key_file: KeyFile | None = None,
                  dbc: str | Path | None = None) -> dict[str, Any]:
    """Outcomes on every preset and SecOC's cost on each; plain values, ready for JSON."""
    path = dbc if dbc is not None else default_dbc_path()
    db = load_database(path)
    contract = Contract.from_database(db, path=path)
    outcomes, costs = [], []
    for preset in presets:
        veh = vehicle.replace(preset=preset)
        outcomes += run_attacks(veh, controller, attacks, key_file=key_file, dbc=dbc)
        costs.append(secoc_cost(preset, db, contract, controller_period_s=controller.period_s))
    return {"scenario": vehicle.scenario.name, "outcomes": [o.to_dict() for o in outcomes],
            "secoc_cost": [c.to_dict() for c in costs]}


def _s(value: float | None, unit: float = 1e3, digits: int = 1) -> str:
    return "never" if value is None else f"{value * unit:.{digits}f}"


def markdown(report: dict[str, Any]) -> str:
    """The two tables of the README: outcomes per attack × defence, and SecOC's cost per bus."""
    lines = [
        "| bus | attack | defence | attack frames | used by the vehicle | rejected | peak \\|r − r_d\\| (deg/s) "
        "| caused (deg/s) | fallback after (ms) | resumed after end (ms) | loop delay max (ms) | added (ms) "
        "| controller bus-offs |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for o in report["outcomes"]:
        rejected = ", ".join(f"{k} {v}" for k, v in o["rejected"].items()) or "0"
        lines.append(
            f"| {o['bus']} | {o['attack']} | {o['defence']} | {o['sent']} | {o['used']} | {rejected} "
            f"| {o['peak_dev_deg_s']:.2f} | {o['caused_deg_s']:+.2f} | {_s(o['fallback_after_s'], digits=0)} "
            f"| {_s(o['resumed_after_s'], digits=0)} | {_s(o['loop_delay_max_s'], digits=2)} "
            f"| {_s(o['loop_delay_added_s'], digits=2)} | {o['bus_offs']} |")
    lines += [
        "",
        "| bus | bit rates | command classical, worst case | command with SecOC (CAN FD, 12 bytes), worst case "
        "| worst-case loop delay | with SecOC |",
        "|---|---|---|---|---|---|",
    ]
    for c in report["secoc_cost"]:
        arb, data = c["secured_worst_bits"]
        rates = f"{c['bitrate'] // 1000} / {(c['data_bitrate'] or c['bitrate']) // 1000} kbit/s"
        lines.append(
            f"| {c['bus']} | {rates} | {c['classic_worst_bits']} bits = {c['classic_worst_s'] * 1e6:.1f} µs "
            f"| {arb} + {data} bits = {c['secured_worst_s'] * 1e6:.1f} µs "
            f"| {_s(c['loop_delay_worst_s'], digits=3)} ms | {_s(c['loop_delay_worst_secoc_s'], digits=3)} ms |")
    return "\n".join(lines)
