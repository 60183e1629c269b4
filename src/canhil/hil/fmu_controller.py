"""A co-simulation FMU as the controller under test, on the generic adapter :class:`canhil.fmu.Fmu`.

Its variables are matched to the DBC's signals by name (an FMU input called ``YawRate`` gets the yaw rate, an
output called ``FyfDemand`` is the demand), or by a mapping file (TOML) for other names::

    period_s = 0.01          # optional: else the FMU's default experiment step size
    u_max = 1125.0           # optional: else the vehicle's front-force limit
    [inputs]                 # DBC signal = FMU input variable
    YawRate = "r_meas"
    [outputs]                # DBC signal = FMU output variable
    FyfDemand = "u"
    [parameters]             # FMU variable = start value, set before initialisation
    kp = -20000.0

Every FMU input must have a source (a signal of its name, or a mapping), and ``FyfDemand`` an output. At each
controller period the inputs are set, the FMU steps from k·period_s to (k + 1)·period_s on its own time grid, and
the outputs are read: the FMU always steps by its period, as a discrete controller does, whatever the ECU's
phase.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from canhil.codec.dbc import default_dbc_path
from canhil.codec.messages import Contract
from canhil.codec.network import load_network
from canhil.ecu.dut import OUTPUTS, controller_inputs
from canhil.errors import FmuError, ParseError
from canhil.files import read_toml
from canhil.fmu import Fmu

MAPPING_KEYS = ("period_s", "u_max", "inputs", "outputs", "parameters")


class FmuController:
    """A controller under test made of an FMU (see the module docstring for the mapping file)."""

    def __init__(self, path: str | Path, mapping: str | Path | Mapping[str, Any] | None = None, *,
                 period_s: float | None = None, u_max: float | None = None) -> None:
        table = _mapping(mapping)
        self.name = Path(path).name
        self.fmu = Fmu(path, start_values=table.get("parameters", {}))
        fmu = self.fmu
        sensor_inputs, chassis_inputs = controller_inputs(Contract.from_database(load_network(default_dbc_path())))
        known = set(sensor_inputs) | set(chassis_inputs)
        by_variable = {var: sig for sig, var in table.get("inputs", {}).items()}
        for signal in table.get("inputs", {}):
            if signal not in known:
                raise FmuError(f"{self.name}: mapping [inputs] names {signal!r}, not a signal a controller gets "
                               f"(those are: {', '.join(sorted(known))})")
        self._inputs: list[tuple[str, str]] = []  # (DBC signal, FMU variable)
        for var in fmu.names("input"):
            signal = by_variable.get(var, var)
            if signal not in known:
                raise FmuError(f"{self.name}: FMU input {var!r} has no source: name it after a signal "
                               f"({', '.join(sorted(known))}) or map it in the mapping file's [inputs]")
            self._inputs.append((signal, var))
        for var in by_variable:
            if fmu.variable(var).causality != "input":
                raise FmuError(f"{self.name}: mapping [inputs] maps to {var!r}, which is not an input of the FMU")
        out_map = dict(table.get("outputs", {}))
        for signal in out_map:
            if signal not in OUTPUTS:
                raise FmuError(f"{self.name}: mapping [outputs] names {signal!r}; a controller returns "
                               f"{' and '.join(OUTPUTS)}")
        outputs = set(fmu.names("output"))
        self._outputs: list[tuple[str, str]] = []
        for signal in OUTPUTS:
            var = out_map.get(signal, signal)
            if var in outputs:
                self._outputs.append((signal, var))
            elif signal in out_map:
                raise FmuError(f"{self.name}: mapping [outputs] maps {signal} to {var!r}, which is not an output of "
                               f"the FMU (its outputs: {', '.join(sorted(outputs)) or 'none'})")
        if not any(signal == "FyfDemand" for signal, _ in self._outputs):
            raise FmuError(f"{self.name}: no output for FyfDemand: name an FMU output FyfDemand or map one in the "
                           f"mapping file's [outputs] (its outputs: {', '.join(sorted(outputs)) or 'none'})")
        self._in_refs = fmu.references(var for _, var in self._inputs)
        self._out_refs = fmu.references(var for _, var in self._outputs)
        self._in_signals = [signal for signal, _ in self._inputs]
        self._out_signals = [signal for signal, _ in self._outputs]
        period = period_s if period_s is not None else table.get("period_s", fmu.default_step_s)
        if period is None:
            raise FmuError(f"{self.name}: the FMU gives no default step size: give period_s in a mapping file")
        self.period_s = period
        chosen = u_max if u_max is not None else table.get("u_max")
        if chosen is not None:
            self.u_max = chosen
        self._k = 0  # steps done: the FMU's time is k·period_s

    def step(self, t_s: float, inputs: Mapping[str, float]) -> dict[str, float]:
        """Set the inputs, step one period, read the outputs."""
        fmu = self.fmu
        fmu.set_reals(self._in_refs, [inputs[s] for s in self._in_signals])
        fmu.do_step(self._k * self.period_s, self.period_s)
        self._k += 1
        return dict(zip(self._out_signals, fmu.get_reals(self._out_refs)))

    def reset(self) -> None:
        """A fresh instance at time 0."""
        self.fmu.reset()
        self._k = 0

    def close(self) -> None:
        self.fmu.close()


def _mapping(mapping: str | Path | Mapping[str, Any] | None) -> dict[str, Any]:
    if mapping is None:
        return {}
    source = "mapping"
    if isinstance(mapping, (str, Path)):
        source = str(mapping)
        mapping = read_toml(mapping, "FMU mapping file")
    table = dict(mapping)
    for key in table:
        if key not in MAPPING_KEYS:
            raise ParseError(f"unknown key {key!r} (known: {', '.join(MAPPING_KEYS)})", path=source)
    for key in ("inputs", "outputs", "parameters"):
        value = table.get(key, {})
        if not isinstance(value, Mapping):
            raise ParseError(f"[{key}] must be a table", path=source)
        for name, item in value.items():
            want = (int, float) if key == "parameters" else str
            if isinstance(item, bool) or not isinstance(item, want):
                kind = "a number" if key == "parameters" else "an FMU variable name (a string)"
                raise ParseError(f"[{key}] {name} must be {kind}, got {item!r}", path=source)
    for key in ("period_s", "u_max"):
        value = table.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0):
            raise ParseError(f"{key} must be a positive number, got {value!r}", path=source)
    return table
