"""The 1-DOF inertia of inertia.py as an FMI 3.0 co-simulation FMU, made with pythonfmu3
(an exporter this project did not write):

    J dω/dt = tau - b ω,   dφ/dt = ω      (φ reported in degrees)

do_step integrates exactly for a torque held over the step (zero-order hold).

Build: pythonfmu3 build -f inertia3.py -d <out dir>   (gives Inertia3.fmu)
"""
import math

from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64


class Inertia3(Fmi3Slave):
    author = "rig-fmu-host tests"
    description = "1-DOF inertia with viscous friction (FMI 3.0)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.J = 0.5      # kg m2
        self.b = 2.0      # N m s/rad
        self.tau = 0.0    # N m
        self.phi_deg = 0.0
        self.omega = 0.0  # rad/s
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("J", causality=Fmi3Causality.parameter,
                                       variability=Fmi3Variability.fixed))
        self.register_variable(Float64("b", causality=Fmi3Causality.parameter,
                                       variability=Fmi3Variability.fixed))
        self.register_variable(Float64("tau", causality=Fmi3Causality.input))
        self.register_variable(Float64("phi_deg", causality=Fmi3Causality.output))
        self.register_variable(Float64("omega", causality=Fmi3Causality.output))

    def do_step(self, current_time, step_size):
        a = self.b / self.J
        w_inf = self.tau / self.b
        e = math.exp(-a * step_size)
        phi = math.radians(self.phi_deg)
        phi += w_inf * step_size + (self.omega - w_inf) * (1.0 - e) / a
        self.omega = w_inf + (self.omega - w_inf) * e
        self.phi_deg = math.degrees(phi)
        self.time = current_time + step_size
        return True
