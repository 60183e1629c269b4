"""canhil's single-track plant written again, from its documentation, as an FMI 2.0 co-simulation FMU (pythonfmu).

Nothing of canhil is imported: the equations are those of the plant's docstring (canhil.vehicle.plant) and of
docs/plants.md, the numbers the paper's car (Wang et al. 2016, Table 1). It models its own steering actuator
(input SteerAngleCmd): first-order lag, rate limit and angle limit, solved exactly over a step; its speed is
imposed (input VehSpeed) and the road's friction set from the scenario (parameter RoadFriction).
Each communication step is one fourth-order Runge-Kutta step, the actuator's exact angle at its stages.

fail_after_s and nan_after_s make it misbehave for the tests: a step from that time on fails, or gives NaN.

Build: python -m pythonfmu build -f single_track.py  (gives SingleTrack.fmu)
"""

import math

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

G = 9.81


def actuator(delta, target, h, lag, rate):
    """The road-wheel angle h seconds on, for d(delta)/dt = clip((target - delta) / lag, +-rate)."""
    error = target - delta
    linear_band = rate * lag  # below this error the lag alone sets the rate
    if abs(error) > linear_band:
        ramp = (abs(error) - linear_band) / rate  # how long the rate limit holds
        if h <= ramp:
            return delta + math.copysign(rate * h, error)
        h -= ramp
        error = math.copysign(linear_band, error)
    return target if lag == 0.0 else target - error * math.exp(-h / lag)


def fiala(alpha, c_alpha, mu_fz):
    """Brush tyre: mu Fz (1 - (1 - |z|)^3) sign z, z = C tan(alpha) / (3 mu Fz), saturated at |z| >= 1."""
    z = c_alpha * math.tan(alpha) / (3.0 * mu_fz)
    if abs(z) >= 1.0:
        return math.copysign(mu_fz, z)
    return math.copysign(mu_fz * (1.0 - (1.0 - abs(z)) ** 3), z)


class SingleTrack(Fmi2Slave):
    description = "canhil's single-track plant with its steering actuator, written independently"
    default_experiment = DefaultExperiment(step_size=0.001)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.m, self.iz, self.lf, self.lr = 1500.0, 2500.0, 1.3, 1.4
        self.cr, self.kus, self.RoadFriction = 45000.0, 0.002, 0.3
        self.steer_lag, self.steer_rate, self.steer_max = 0.005, 1.0, 0.35
        self.fail_after_s = self.nan_after_s = 1e9
        self.SteerAngleCmd = 0.0
        self.VehSpeed = 30.0
        self.vy = self.r = self.delta = 0.0
        self.YawRate = self.LatAccel = self.LatVelocity = self.FyfActual = self.SteerAngleActual = 0.0
        for name in ("m", "iz", "lf", "lr", "cr", "kus", "RoadFriction", "steer_lag", "steer_rate", "steer_max",
                     "fail_after_s", "nan_after_s"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        for name in ("SteerAngleCmd", "VehSpeed"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in ("YawRate", "LatAccel", "LatVelocity", "FyfActual", "SteerAngleActual"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        l = self.lf + self.lr
        self.cf = self.lr / (self.kus * l * l / self.m + self.lf / self.cr)  # the front stiffness that gives kus
        self.front_load = self.m * G * self.lr / l
        self.rear_load = self.m * G * self.lf / l
        self.publish()

    def forces(self, vy, r, delta, vx):
        mu = self.RoadFriction
        front = fiala(delta - math.atan((vy + self.lf * r) / vx), self.cf, mu * self.front_load)
        rear = fiala(-math.atan((vy - self.lr * r) / vx), self.cr, mu * self.rear_load)
        return front, rear

    def slopes(self, vy, r, delta, vx):
        front, rear = self.forces(vy, r, delta, vx)
        lateral = front * math.cos(delta)
        return (lateral + rear) / self.m - vx * r, (self.lf * lateral - self.lr * rear) / self.iz

    def do_step(self, current_time, step_size):
        if current_time >= self.fail_after_s:
            return False
        h, vx = step_size, self.VehSpeed
        target = max(-self.steer_max, min(self.steer_max, self.SteerAngleCmd))
        args = (self.delta, target)
        d_half = actuator(*args, 0.5 * h, self.steer_lag, self.steer_rate)
        d_end = actuator(*args, h, self.steer_lag, self.steer_rate)
        vy, r = self.vy, self.r
        a1, b1 = self.slopes(vy, r, self.delta, vx)
        a2, b2 = self.slopes(vy + 0.5 * h * a1, r + 0.5 * h * b1, d_half, vx)
        a3, b3 = self.slopes(vy + 0.5 * h * a2, r + 0.5 * h * b2, d_half, vx)
        a4, b4 = self.slopes(vy + h * a3, r + h * b3, d_end, vx)
        self.vy = vy + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        self.r = r + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        self.delta = d_end
        self.publish()
        if current_time + h > self.nan_after_s:
            self.YawRate = math.nan
        return True

    def publish(self):
        front, rear = self.forces(self.vy, self.r, self.delta, self.VehSpeed)
        self.YawRate, self.LatVelocity, self.SteerAngleActual = self.r, self.vy, self.delta
        self.FyfActual = front  # in the tyre's frame, as canhil's FyfActual
        self.LatAccel = (front * math.cos(self.delta) + rear) / self.m  # dvy/dt + vx r
