"""The seam between the controller ECU and what computes its command: a packaged law or the user's controller.

The controller ECU (:mod:`canhil.ecu.controller_ecu`) does everything around the law, the same for every law: E2E
checks and counters, timeouts and FALLBACK, the clamp of Fyf to ±u_max and its SATURATED status, the inner force
loop of eq. (49), ``EchoSampleTime`` and ``CtrlStatus``. It asks a :class:`Law` for one thing per period: the
front-force demand before the clamp (and the steering angle, if the law steers itself) from the newest valid
sensor values. :class:`PackagedLaw` is the controller files' gain-vector law; :class:`canhil.ecu.dut.DutLaw`
adapts any object with ``period_s`` and ``step(t_s, inputs)``.
"""

from __future__ import annotations

from typing import Any, Protocol

from canhil.control.law import ControllerFile, PiLaw
from canhil.vehicle.manoeuvres import yaw_rate_reference
from canhil.vehicle.params import VehicleParams


class LawFault(Exception):
    """A law had no usable command this period (the user's controller raised, returned NaN, ...): the ECU sends
    ``CtrlStatus`` FAULT, which the vehicle does not apply. The law has recorded what happened."""


class Law(Protocol):
    """What the controller ECU computes its command with."""

    name: str  # for the summary
    u_max: float  # N: the ECU clamps |FyfDemand| to this and says SATURATED when it did
    needs_chassis: bool  # the ECU computes only while VDM_Chassis data are fresh as well
    vehicle: VehicleParams  # what the ECU's inner force loop and steering clamp know of the car
    inner: dict[str, Any]  # the inner force loop's settings (:func:`canhil.control.inner.make_inner_loop`)

    def reset(self) -> None:
        """Forget the state of the run so far (at the start, and when the ECU enters FALLBACK or FAULT); may
        raise :class:`LawFault`."""
        ...

    def step(self, now_ns: int, dt_s: float, sensors: dict[str, float],
             chassis: dict[str, float] | None) -> tuple[float, float | None]:
        """``(FyfDemand before the clamp, SteerAngleCmd or None)`` from the newest valid values of VDM_Sensors and
        (None when not fresh) VDM_Chassis; None for the angle: the ECU's inner force loop steers. May raise
        :class:`LawFault`."""
        ...

    def summary(self) -> dict[str, Any]:
        """What the ECU's summary adds for this law (nothing for the packaged laws)."""
        ...


class PackagedLaw:
    """A controller file's law: Fyf = K·ξ (:class:`canhil.control.law.PiLaw`), tracking the reference r_d of
    eq. (50); the ECU clamps it and its inner force loop steers."""

    def __init__(self, cf: ControllerFile) -> None:
        self.cf = cf
        self.name = cf.law
        self.u_max = cf.u_max
        self.vehicle = VehicleParams.from_dict(cf.vehicle)
        self.inner = cf.inner
        self.needs_chassis = cf.needs_vy or cf.inner.get("kind") == "inversion"
        self._pi = PiLaw(cf)

    def reset(self) -> None:
        self._pi.reset()

    def step(self, now_ns: int, dt_s: float, sensors: dict[str, float],
             chassis: dict[str, float] | None) -> tuple[float, float | None]:
        vy = chassis["LatVelocity"] if (chassis is not None and self.cf.needs_vy) else None
        vx = max(sensors["VehSpeed"], 1.0)
        r_ref = yaw_rate_reference(sensors["SteerWheelReq"], vx, self.vehicle)
        return self._pi.update(sensors["YawRate"], r_ref, vy, dt_s).fyf_unclamped, None

    def summary(self) -> dict[str, Any]:
        return {}
