"""The CommonRoad single-track model as an FMI 2.0 co-simulation FMU (pythonfmu): the library's own
vehicle_dynamics_st (commonroad-vehicle-models, import vehiclemodels), the BMW 320i set (parameters_vehicle2).

Behind canhil's steering actuator: the library's steering-angle velocity input u1 is canhil's SteerRate (the
actuator's mean rate over the step), so the library integrates its angle state to the actuator's angle (as far
as its own steering limits let it). The speed is the model's own (no longitudinal input: u2 = 0), started at
InitialSpeed. Each communication step is SUBSTEPS fourth-order Runge-Kutta steps of the library's function.

Outputs, from the library's states (x3 steering angle, x4 speed v, x6 yaw rate, x7 slip angle beta at the centre
of mass) and its own equations: VehSpeed = v cos(beta), LatVelocity = v sin(beta), YawRate = x6,
LatAccel = d(v sin beta)/dt + v cos(beta) x6, FyfActual = the front axle's linear tyre force of the model,
mu C_Sf m g lr / l (delta - beta - lf x6 / v) with the load it uses, SteerAngleActual = x3.

Build: python -m pythonfmu build -f commonroad_st.py  (gives CommonRoadSt.fmu)
"""

import math

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

SUBSTEPS = 2


def rk4(f, x, u, h):
    """One fourth-order Runge-Kutta step of dx/dt = f(x, u) over h, u held."""
    k1 = f(x, u)
    k2 = f([a + 0.5 * h * b for a, b in zip(x, k1)], u)
    k3 = f([a + 0.5 * h * b for a, b in zip(x, k2)], u)
    k4 = f([a + h * b for a, b in zip(x, k3)], u)
    return [a + h / 6.0 * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]


def outputs(x, dx, p):
    """(VehSpeed, LatVelocity, YawRate, LatAccel, FyfActual, SteerAngleActual) of state x with derivative dx."""
    delta, v, r, beta = x[2], x[3], x[5], x[6]
    lf, lr = p.a, p.b
    front_load = p.m * 9.81 * lr / (lf + lr)  # the model's, at u2 = 0
    c_sf = -p.tire.p_ky1 / p.tire.p_dy1
    fyf = p.tire.p_dy1 * c_sf * front_load * (delta - beta - lf * r / v)
    vx, vy = v * math.cos(beta), v * math.sin(beta)
    ay = dx[3] * math.sin(beta) + v * math.cos(beta) * dx[6] + vx * r
    return vx, vy, r, ay, fyf, delta


class CommonRoadSt(Fmi2Slave):
    description = "vehicle_dynamics_st of commonroad-vehicle-models, BMW 320i"
    default_experiment = DefaultExperiment(step_size=0.001)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
        from vehiclemodels.vehicle_dynamics_st import vehicle_dynamics_st

        self.p = parameters_vehicle2()
        self.f = lambda x, u: vehicle_dynamics_st(x, u, self.p)
        self.InitialSpeed = 20.0
        self.SteerRate = 0.0
        self.VehSpeed = self.LatVelocity = self.YawRate = self.LatAccel = self.FyfActual = 0.0
        self.SteerAngleActual = 0.0
        self.x = []
        self.register_variable(Real("InitialSpeed", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed))
        self.register_variable(Real("SteerRate", causality=Fmi2Causality.input))
        for name in ("VehSpeed", "LatVelocity", "YawRate", "LatAccel", "FyfActual", "SteerAngleActual"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        self.x = [0.0, 0.0, 0.0, self.InitialSpeed, 0.0, 0.0, 0.0]
        self.publish()

    def do_step(self, current_time, step_size):
        u = [self.SteerRate, 0.0]
        h = step_size / SUBSTEPS
        for _ in range(SUBSTEPS):
            self.x = rk4(self.f, self.x, u, h)
        self.publish()
        return True

    def publish(self):
        dx = self.f(self.x, [self.SteerRate, 0.0])
        (self.VehSpeed, self.LatVelocity, self.YawRate, self.LatAccel, self.FyfActual,
         self.SteerAngleActual) = outputs(self.x, dx, self.p)
