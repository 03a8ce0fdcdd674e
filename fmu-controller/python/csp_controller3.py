"""The built-in `csp` controller (target-rt/src/controller/motion.rs) as an FMI 3.0
co-simulation FMU made with pythonfmu3, for target-rt --controller-fmu (matched by name, no
mapping file): position commands (CSP) with velocity and gravity feed-forward,

    x_position = x_theta_ref, x_velocity_ff = x_omega_ref, x_torque_ff = -G sin(x_theta)

Build: pythonfmu3 build -f csp_controller3.py -d <out dir>   (gives CspController3.fmu)
"""
import math

from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64

AXES = ("x", "y")
# target-rt's nominal G (upright: tau_g = -G sin(theta)), its gravity_ff default.
GRAVITY_FF = 10.59 * 1.02


class CspController3(Fmi3Slave):
    author = "hil-rig"
    description = "CSP pass-through of the reference with velocity and gravity feed-forward, FMI 3.0"
    outputs = ("position", "velocity_ff", "torque_ff")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.gravity_ff = GRAVITY_FF  # N m
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("gravity_ff", causality=Fmi3Causality.parameter,
                                       variability=Fmi3Variability.tunable))
        for a in AXES:
            for s in ("theta", "theta_ref", "omega_ref"):
                setattr(self, f"{a}_{s}", 0.0)
                self.register_variable(Float64(f"{a}_{s}", causality=Fmi3Causality.input))
            for o in self.outputs:
                setattr(self, f"{a}_{o}", 0.0)
                self.register_variable(Float64(f"{a}_{o}", causality=Fmi3Causality.output))

    def hold(self, a):
        return -self.gravity_ff * math.sin(getattr(self, f"{a}_theta"))

    def do_step(self, current_time, step_size):
        for a in AXES:
            setattr(self, f"{a}_position", getattr(self, f"{a}_theta_ref"))
            setattr(self, f"{a}_velocity_ff", getattr(self, f"{a}_omega_ref"))
            setattr(self, f"{a}_torque_ff", self.hold(a))
        self.time = current_time + step_size
        return True
