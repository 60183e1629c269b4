"""The yaw-rate reference r_d of the paper's eq. (50), as the packaged laws track it."""

from __future__ import annotations

from canhil.vehicle.manoeuvres import yaw_rate_reference as _reference
from canhil.vehicle.params import VehicleParams

_VEHICLE = VehicleParams()
MIN_SPEED_M_S = 1.0  # the packaged laws take the speed as at least this (r_d stays finite when standing)


def yaw_rate_reference(steer_wheel_rad: float, vx_m_s: float) -> float:
    """r_d = vx·δ / (l·(1 + kus·vx²)) in rad/s, with the packaged vehicle's wheelbase l = 2.7 m and stability
    factor kus = 0.002 s²/m², and vx taken as at least 1 m/s: the very reference the packaged laws use
    (``steer_wheel_rad`` is the ``SteerWheelReq`` input, ``vx_m_s`` the ``VehSpeed`` input)."""
    return _reference(steer_wheel_rad, max(vx_m_s, MIN_SPEED_M_S), _VEHICLE)
