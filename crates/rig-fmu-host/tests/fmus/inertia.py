"""A 1-DOF inertia with viscous friction, as an FMI 2.0 co-simulation FMU (pythonfmu).

    J dω/dt = tau - b ω,   dφ/dt = ω

The angle is reported in degrees on purpose, so that the host's unit scale is exercised.
do_step integrates exactly for a torque held over the step (zero-order hold), so the
trajectory equals the analytic solution up to rounding.

An ideal clamp (a stand-in for a holding brake, to exercise the host's brake mapping over
FMI 2.0): while the Boolean input `clamp` is true or the Real input `clamp_cmd` is > 0.5, a
step ends at rest with φ unchanged; `clamped` (Boolean output) tells whether the last step
was clamped, `clamp_torque` is the torque it carried (tau, load convention).

Build: pythonfmu build -f inertia.py -d <out dir>   (gives Inertia.fmu)
"""
import math

from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real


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
        self.clamp = False
        self.clamp_cmd = 0.0
        self.clamped = False
        self.clamp_torque = 0.0  # N m
        self.register_variable(Real("J", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed))
        self.register_variable(Real("b", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.fixed))
        self.register_variable(Real("tau", causality=Fmi2Causality.input))
        self.register_variable(Real("phi_deg", causality=Fmi2Causality.output,
                                    initial=Fmi2Initial.exact))
        self.register_variable(Real("omega", causality=Fmi2Causality.output,
                                    initial=Fmi2Initial.exact))
        self.register_variable(Boolean("clamp", causality=Fmi2Causality.input,
                                       variability=Fmi2Variability.discrete))
        self.register_variable(Real("clamp_cmd", causality=Fmi2Causality.input,
                                    variability=Fmi2Variability.discrete))
        self.register_variable(Boolean("clamped", causality=Fmi2Causality.output,
                                       initial=Fmi2Initial.exact,
                                       variability=Fmi2Variability.discrete))
        self.register_variable(Real("clamp_torque", causality=Fmi2Causality.output,
                                    initial=Fmi2Initial.exact))

    def do_step(self, current_time, step_size):
        self.clamped = bool(self.clamp) or self.clamp_cmd > 0.5
        if self.clamped:
            self.omega = 0.0
            self.clamp_torque = self.tau
            return True
        self.clamp_torque = 0.0
        a = self.b / self.J
        w_inf = self.tau / self.b
        e = math.exp(-a * step_size)
        phi = math.radians(self.phi_deg)
        phi += w_inf * step_size + (self.omega - w_inf) * (1.0 - e) / a
        self.omega = w_inf + (self.omega - w_inf) * e
        self.phi_deg = math.degrees(phi)
        return True
