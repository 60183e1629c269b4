"""One FMI 2.0 / 3.0 co-simulation FMU, run with fmpy: open and check it, find variables, set and get by
reference, step; and the mapping file that matches an FMU's variables to what canhil gives and takes.

Written here, over fmpy's own classes, because fmpy's ``simulate_fmu`` runs a whole simulation on its own time
grid, and canhil must step the FMU from its own clock (a controller ECU's task, a plant's steps between bus
events). This module knows nothing of what the FMU stands for: :class:`canhil.hil.FmuController` maps a
controller FMU's variables to the DBC's signals, :class:`canhil.vehicle.fmu_plant.FmuPlant` a plant FMU's to the
vehicle ECU's, both with a mapping file read by :func:`read_mapping`. Only ``Real`` (FMI 2) and ``Float64``
(FMI 3) variables are set and read. Every failure is one line naming the file: missing, not an FMU, model exchange
only, an FMI version fmpy cannot run, a variable that is not there, a call that fails.

fmpy is imported when an FMU is opened, not before: it is an optional dependency (the ``fmu`` extra).
"""

from __future__ import annotations

import weakref
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from canhil.errors import FileAccessError, FmuError, ParseError
from canhil.files import read_toml

REAL_TYPES = ("Real", "Float64")
TABLES = ("inputs", "outputs", "parameters")  # the tables of every mapping file


class Variable(NamedTuple):
    """A model variable as the model description declares it."""

    name: str
    causality: str  # input, output, parameter, local, independent, ...
    type: str  # Real (FMI 2), Float64 (FMI 3), Integer, Boolean, ...
    value_reference: int
    start: str | None


class Fmu:
    """An FMU instance, initialised at time 0 and ready to step (``with Fmu(path) as fmu: ...`` closes it).

    With ``start=False`` the FMU is opened and checked but not instantiated: a caller whose start values depend
    on the variables (which of them the FMU has) reads them first, then calls :meth:`start`."""

    def __init__(self, path: str | Path, *, start_values: Mapping[str, float] | None = None,
                 instance_name: str = "canhil", start: bool = True) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            reason = "not a file" if self.path.exists() else "not found"
            raise FileAccessError(f"cannot read FMU {self.path}: {reason}")
        try:  # here, not at the top: every run names the FMU plant's module, few open an FMU (shutil: fmpy's too)
            import shutil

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
        # may each doStep take a step of its own length (FMI 2 and 3 name the capability alike)
        self.variable_step = bool(md.coSimulation.canHandleVariableCommunicationStepSize)
        self.guid = md.guid
        self.variables: dict[str, Variable] = {
            v.name: Variable(v.name, v.causality, v.type, v.valueReference, v.start) for v in md.modelVariables}
        step = md.defaultExperiment.stepSize if md.defaultExperiment is not None else None
        self.default_step_s: float | None = float(step) if step else None
        self._start_values = self._checked(start_values)
        self._dir = fmpy.extract(str(self.path))
        self._cleanup = weakref.finalize(self, shutil.rmtree, self._dir, ignore_errors=True)
        self._instance_name = instance_name
        self._slave: Any = None
        if start:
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

    def start(self, start_values: Mapping[str, float] | None = None) -> None:
        """Instantiate and initialise at time 0 with these start values (after ``Fmu(path, start=False)``)."""
        self._start_values = self._checked(start_values)
        self.reset()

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
    def _checked(self, start_values: Mapping[str, float] | None) -> dict[str, float]:
        values = dict(start_values or {})
        for name in values:
            self.variable(name)
        return values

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


def bind(fmu: Fmu, mapped: Mapping[str, str], names: Mapping[str, str], *, table: str, what: str) -> dict[str, str]:
    """name → FMU variable for each of ``names`` (a name → the causality its variable must have) the FMU offers:
    the variable ``mapped`` (a mapping file's ``table``) gives the name, else the variable of the name's own, if
    it has that causality and is not mapped to another name. A mapped name that is not among ``names`` (``what``
    says what those are), or a mapped variable that is missing or of another causality, is an FmuError."""
    for name, var in mapped.items():
        if name not in names:
            raise FmuError(f"{fmu.path.name}: mapping [{table}] names {name!r}, not {what} (those are: "
                           f"{', '.join(sorted(names))})")
        causality = names[name]
        if var not in fmu.variables or fmu.variables[var].causality != causality:
            have = ", ".join(sorted(fmu.names(causality))) or "none"
            raise FmuError(f"{fmu.path.name}: mapping [{table}] maps {name} to {var!r}, which is not {_a(causality)} "
                           f"of the FMU (its {causality}s: {have})")
    taken = set(mapped.values())
    out = {}
    for name, causality in names.items():
        if name in mapped:
            out[name] = mapped[name]
        elif name not in taken and name in fmu.variables and fmu.variables[name].causality == causality:
            out[name] = name
    return out


def _a(word: str) -> str:
    return ("an " if word[0] in "aeiou" else "a ") + word


def read_mapping(mapping: str | Path | Mapping[str, Any] | None, scalars: Sequence[str] = ()) -> dict[str, Any]:
    """A mapping file (TOML) or table, checked: ``[inputs]`` and ``[outputs]`` map canhil's names to FMU variable
    names (strings), ``[parameters]`` FMU variables to start values (numbers), and ``scalars`` name the positive
    numbers the file may hold besides (a controller's ``period_s``, ...). What the names mean is the caller's
    to check; a key that is none of these is a :class:`ParseError` naming the file."""
    if mapping is None:
        return {}
    source = "mapping"
    if isinstance(mapping, (str, Path)):
        source = str(mapping)
        mapping = read_toml(mapping, "FMU mapping file")
    table = dict(mapping)
    known = (*scalars, *TABLES)
    for key in table:
        if key not in known:
            raise ParseError(f"unknown key {key!r} (known: {', '.join(known)})", path=source)
    for key in TABLES:
        value = table.get(key, {})
        if not isinstance(value, Mapping):
            raise ParseError(f"[{key}] must be a table", path=source)
        for name, item in value.items():
            want = (int, float) if key == "parameters" else str
            if isinstance(item, bool) or not isinstance(item, want):
                kind = "a number" if key == "parameters" else "an FMU variable name (a string)"
                raise ParseError(f"[{key}] {name} must be {kind}, got {item!r}", path=source)
    for key in scalars:
        value = table.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0):
            raise ParseError(f"{key} must be a positive number, got {value!r}", path=source)
    return table


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
