"""One FMI 2.0 / 3.0 co-simulation FMU, run with fmpy: open and check it, find variables, set and get by
reference, step.

Written here, over fmpy's own classes, because fmpy's ``simulate_fmu`` runs a whole simulation on its own time
grid, and canhil must step the FMU from its own clock (a controller ECU's task, later a plant's tick). This module
knows nothing of what the FMU stands for: :class:`canhil.hil.FmuController` maps a controller FMU's variables to
the DBC's signals, and a plant FMU can be built on the same :class:`Fmu`. Only ``Real`` (FMI 2) and ``Float64``
(FMI 3) variables are set and read. Every failure is one line naming the file: missing, not an FMU, model exchange
only, an FMI version fmpy cannot run, a variable that is not there, a call that fails.

fmpy is imported when an FMU is opened, not before: it is an optional dependency (the ``fmu`` extra).
"""

from __future__ import annotations

import shutil
import weakref
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from canhil.errors import FileAccessError, FmuError

REAL_TYPES = ("Real", "Float64")


class Variable(NamedTuple):
    """A model variable as the model description declares it."""

    name: str
    causality: str  # input, output, parameter, local, independent, ...
    type: str  # Real (FMI 2), Float64 (FMI 3), Integer, Boolean, ...
    value_reference: int
    start: str | None


class Fmu:
    """An FMU instance, initialised at time 0 and ready to step (``with Fmu(path) as fmu: ...`` closes it)."""

    def __init__(self, path: str | Path, *, start_values: Mapping[str, float] | None = None,
                 instance_name: str = "canhil") -> None:
        self.path = Path(path)
        if not self.path.is_file():
            reason = "not a file" if self.path.exists() else "not found"
            raise FileAccessError(f"cannot read FMU {self.path}: {reason}")
        try:
            import fmpy
            from fmpy import read_model_description
        except ImportError:
            raise FmuError(f"{self.path}: running an FMU needs fmpy (pip install 'canhil[fmu]')") from None
        try:
            md = read_model_description(str(self.path), validate=False)
        except Exception as exc:  # noqa: BLE001 - a zip without a model description, bad XML, ...: all "not an FMU"
            raise FmuError(f"{self.path}: not an FMU ({type(exc).__name__}: {_first_line(exc)})") from None
        self.fmi_version = str(md.fmiVersion)
        if not self.fmi_version.startswith(("2.", "3.")):
            raise FmuError(f"{self.path}: FMI {self.fmi_version}; canhil runs FMI 2.0 and 3.0 FMUs")
        if md.coSimulation is None:
            raise FmuError(f"{self.path}: a model-exchange FMU; canhil runs co-simulation FMUs (export it for "
                           "co-simulation)")
        self.model_identifier = md.coSimulation.modelIdentifier
        self.guid = md.guid
        self.variables: dict[str, Variable] = {
            v.name: Variable(v.name, v.causality, v.type, v.valueReference, v.start) for v in md.modelVariables}
        step = md.defaultExperiment.stepSize if md.defaultExperiment is not None else None
        self.default_step_s: float | None = float(step) if step else None
        self._start_values = dict(start_values or {})
        for name in self._start_values:
            self.variable(name)
        self._dir = fmpy.extract(str(self.path))
        self._cleanup = weakref.finalize(self, shutil.rmtree, self._dir, ignore_errors=True)
        self._instance_name = instance_name
        self._slave: Any = None
        self._instantiate()

    # -- variables ------------------------------------------------------------------------------------------
    def variable(self, name: str) -> Variable:
        """The variable ``name``; FmuError names it and the variables there are when it is not."""
        try:
            return self.variables[name]
        except KeyError:
            known = ", ".join(sorted(self.variables)) or "none"
            raise FmuError(f"{self.path}: no variable {name!r} (it has: {known})") from None

    def names(self, causality: str) -> tuple[str, ...]:
        """The names of the variables of one causality (``"input"``, ``"output"``, ...), in declared order."""
        return tuple(v.name for v in self.variables.values() if v.causality == causality)

    def references(self, names: Iterable[str]) -> list[int]:
        """The value references of these real variables (for :meth:`set_reals` and :meth:`get_reals`)."""
        refs = []
        for name in names:
            v = self.variable(name)
            if v.type not in REAL_TYPES:
                raise FmuError(f"{self.path}: variable {name!r} is {v.type}; canhil sets and reads Real / Float64 "
                               "variables only")
            refs.append(v.value_reference)
        return refs

    # -- running --------------------------------------------------------------------------------------------
    def set_reals(self, refs: Sequence[int], values: Sequence[float]) -> None:
        self._call("set", self._set, refs, values)

    def get_reals(self, refs: Sequence[int]) -> list[float]:
        return self._call("get", self._get, refs)

    def do_step(self, t_s: float, step_s: float) -> None:
        """Advance from communication point ``t_s`` by ``step_s``."""
        result = self._call(f"doStep at t = {t_s:g} s", self._slave.doStep, t_s, step_s)
        if self.fmi_version.startswith("3.") and result is not None and result[1]:
            raise FmuError(f"{self.path}: the FMU asked to end the simulation at t = {t_s:g} s")

    def reset(self) -> None:
        """Back to the state at time 0 with the start values: a new instance (some exporters' fmi2Reset keeps
        their state, so the instance is freed and made again instead)."""
        self._free()
        self._instantiate()

    def close(self) -> None:
        """Terminate and free the instance and remove the extracted files (idempotent)."""
        self._free()
        self._cleanup()

    def __enter__(self) -> Fmu:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- inside ---------------------------------------------------------------------------------------------
    def _instantiate(self) -> None:
        if self.fmi_version.startswith("2."):
            from fmpy.fmi2 import FMU2Slave as Slave
        else:
            from fmpy.fmi3 import FMU3Slave as Slave
        try:
            slave = Slave(guid=self.guid, unzipDirectory=self._dir, modelIdentifier=self.model_identifier,
                          instanceName=self._instance_name)
            slave.instantiate()
        except Exception as exc:  # noqa: BLE001 - no binary for this platform, a crash in the FMU's own code, ...
            raise FmuError(f"{self.path}: cannot instantiate it ({type(exc).__name__}: {_first_line(exc)})") \
                from None
        self._slave = slave
        if self.fmi_version.startswith("2."):
            self._set, self._get = slave.setReal, slave.getReal
            self._call("setupExperiment", slave.setupExperiment, startTime=0.0)
            self._apply_start_values()
            self._call("enterInitializationMode", slave.enterInitializationMode)
        else:
            self._set, self._get = slave.setFloat64, slave.getFloat64
            self._apply_start_values()
            self._call("enterInitializationMode", slave.enterInitializationMode, startTime=0.0)
        self._call("exitInitializationMode", slave.exitInitializationMode)

    def _apply_start_values(self) -> None:
        if self._start_values:
            names = list(self._start_values)
            self._call("set start values", self._set, self.references(names),
                       [float(self._start_values[n]) for n in names])

    def _call(self, what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except FmuError:
            raise
        except Exception as exc:  # noqa: BLE001 - fmpy's FMICallException and whatever the FMU's code raised
            raise FmuError(f"{self.path}: {what} failed ({_first_line(exc)})") from None

    def _free(self) -> None:
        slave, self._slave = self._slave, None
        if slave is None:
            return
        for step in (slave.terminate, slave.freeInstance):
            try:
                step()
            except Exception:  # noqa: BLE001, S112 - freeing what failed: nothing more to do about it
                continue


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
