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
from canhil.errors import FmuError
from canhil.fmu import Fmu, bind, read_mapping

SCALARS = ("period_s", "u_max")  # what a controller's mapping file holds besides its tables


class FmuController:
    """A controller under test made of an FMU (see the module docstring for the mapping file)."""

    def __init__(self, path: str | Path, mapping: str | Path | Mapping[str, Any] | None = None, *,
                 period_s: float | None = None, u_max: float | None = None) -> None:
        table = read_mapping(mapping, SCALARS)
        self.name = Path(path).name
        self.fmu = Fmu(path, start_values=table.get("parameters", {}))
        fmu = self.fmu
        sensor_inputs, chassis_inputs = controller_inputs(Contract.from_database(load_network(default_dbc_path())))
        known = sorted(set(sensor_inputs) | set(chassis_inputs))
        inputs = bind(fmu, table.get("inputs", {}), dict.fromkeys(known, "input"), table="inputs",
                      what="a signal a controller gets")
        fed = set(inputs.values())
        for var in fmu.names("input"):
            if var not in fed:
                raise FmuError(f"{self.name}: FMU input {var!r} has no source: name it after a signal "
                               f"({', '.join(known)}) or map it in the mapping file's [inputs]")
        outputs = bind(fmu, table.get("outputs", {}), dict.fromkeys(OUTPUTS, "output"), table="outputs",
                       what="a command a controller returns")
        if "FyfDemand" not in outputs:
            have = ", ".join(sorted(fmu.names("output"))) or "none"
            raise FmuError(f"{self.name}: no output for FyfDemand: name an FMU output FyfDemand or map one in the "
                           f"mapping file's [outputs] (its outputs: {have})")
        self._inputs: list[tuple[str, str]] = list(inputs.items())  # (DBC signal, FMU variable)
        self._outputs: list[tuple[str, str]] = list(outputs.items())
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
