"""A 1-DOF inertia with viscous friction, as an FMI 2.0 co-simulation FMU (pythonfmu).

    J dω/dt = tau - b ω,   dφ/dt = ω

The angle is reported in degrees on purpose, so that the host's unit scale is exercised.
do_step integrates exactly for a torque held over the step (zero-order hold), so the
trajectory equals the analytic solution up to rounding.

Build: pythonfmu build -f inertia.py -d <out dir>   (gives Inertia.fmu)
"""
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class Inertia(Fmi2Slave):
    author = "rig-fmu-host tests"
    description = "1-DOF inertia with viscous friction"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.J = 0.5      # kg m2
        self.b = 2.0      # N m s/rad
        self.tau = 0.0    # N m
        self.phi_deg = 0.0
        self.omega = 0.0  # rad/s
        self.register_variable(Real("J", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed))
        self.register_variable(Real("b", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed))
        self.register_variable(Real("tau", causality=Fmi2Causality.input))
        self.register_variable(Real("phi_deg", causality=Fmi2Causality.output))
        self.register_variable(Real("omega", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        a = self.b / self.J
        w_inf = self.tau / self.b
        e = math.exp(-a * step_size)
        phi = math.radians(self.phi_deg)
        phi += w_inf * step_size + (self.omega - w_inf) * (1.0 - e) / a
        self.omega = w_inf + (self.omega - w_inf) * e
        self.phi_deg = math.degrees(phi)
        return True
