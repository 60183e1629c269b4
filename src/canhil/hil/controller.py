"""What a controller under test is (:class:`Controller`), and loading one from ``path/to/file.py:NAME``."""

from __future__ import annotations

import hashlib
import importlib.util
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

from canhil.ecu.dut import Dut, describe_exception, user_traceback
from canhil.errors import DutError, FileAccessError, InputError
from canhil.hil.fmu_controller import FmuController
from canhil.vehicle.params import VehicleParams


class Controller(Protocol):
    """The controller under test: any object with these two members (and, optionally, two more).

    * ``period_s`` — its task period in seconds (1e-4 to 10): canhil calls :meth:`step` every period;
    * ``step(t_s, inputs)`` — ``t_s`` is the controller ECU's time in seconds, ``inputs`` maps the signal names
      of VDM_Sensors and VDM_Chassis (``YawRate`` rad/s, ``LatAccel`` m/s², ``VehSpeed`` m/s, ``SteerWheelReq``
      rad, ``FyfActual`` N, ``LatVelocity`` m/s, ``SteerAngleActual`` rad) to the physical values of the newest
      valid frames; it returns ``{"FyfDemand": N}`` (canhil's inner force loop then steers) and may add
      ``"SteerAngleCmd": rad`` to steer itself;
    * optional ``u_max`` — its front-force limit in N: canhil clamps FyfDemand to ±u_max and says SATURATED
      (without it, the vehicle's front-force limit, 1125 N);
    * optional ``reset()`` — called at the start of each run and whenever the ECU falls back or faults.
    """

    period_s: float

    def step(self, t_s: float, inputs: Mapping[str, float]) -> Mapping[str, float]:
        ...


def load_controller(spec: str | Path) -> Any:
    """The controller ``spec`` names: ``path/to/file.py:NAME`` (a class, called with no arguments, or a factory
    function) or ``path/to/file.fmu`` (an :class:`FmuController`). The file's folder is put on ``sys.path``
    first, as Python does for a script, so that it may import its neighbours."""
    text = str(spec)
    if text.endswith(".fmu"):
        return FmuController(text)
    path_text, sep, name = text.rpartition(":")
    if not sep or not path_text or not name.isidentifier():
        raise InputError(f"controller {text!r}: give it as FILE.py:NAME (a class or a factory in that file) or "
                         "FILE.fmu")
    path = Path(path_text)
    if not path.is_file():
        raise FileAccessError(f"cannot read controller file {path}: {'not a file' if path.exists() else 'not found'}")
    module = _import(path)
    factory = getattr(module, name, None)
    if factory is None or not callable(factory):
        defined = sorted(k for k, v in vars(module).items() if callable(v) and not k.startswith("_")
                         and getattr(v, "__module__", None) == module.__name__)
        raise DutError(f"{path}: defines no class or factory {name!r} (it defines: {', '.join(defined) or 'none'})")
    try:
        obj = factory()
    except Exception as exc:  # noqa: BLE001 - the user's code: any exception is theirs to see
        raise DutError(f"{path}:{name}() raised {describe_exception(exc)}", user_traceback=user_traceback(exc)) \
            from None
    if obj is None:
        raise DutError(f"{path}:{name}() returned None, not a controller")
    return obj


def _import(path: Path) -> Any:
    """The module of ``path``, under a name of its own (two files of the same name do not collide)."""
    resolved = path.resolve()
    digest = hashlib.sha256(str(resolved).encode()).hexdigest()[:12]
    module_name = f"_canhil_dut_{resolved.stem}_{digest}"
    if module_name in sys.modules:
        return sys.modules[module_name]
    folder = str(resolved.parent)
    if folder not in sys.path:
        sys.path.insert(0, folder)
    loader_spec = importlib.util.spec_from_file_location(module_name, resolved)
    if loader_spec is None or loader_spec.loader is None:
        raise InputError(f"{path}: not a Python file")
    module = importlib.util.module_from_spec(loader_spec)
    sys.modules[module_name] = module
    try:
        loader_spec.loader.exec_module(module)
    except Exception as exc:  # noqa: BLE001 - the user's code: any exception is theirs to see
        del sys.modules[module_name]
        raise DutError(f"{path}: importing it raised {describe_exception(exc)}",
                       user_traceback=user_traceback(exc)) from None
    return module


def as_dut(controller: Any, vehicle: VehicleParams | None = None) -> Dut:
    """``controller`` checked as a controller under test: an object, an FMU path, or ``FILE.py:NAME``."""
    if isinstance(controller, Dut):
        return controller
    name = None
    if isinstance(controller, (str, Path)):
        name = Path(str(controller).rpartition(":")[0] or str(controller)).name
        if not str(controller).endswith(".fmu"):
            name += ":" + str(controller).rpartition(":")[2]
        controller = load_controller(controller)
    if isinstance(controller, FmuController):
        name = name or controller.name
    return Dut(controller, name=name, vehicle=vehicle)
