"""The impedance controller of impedance_controller.py as an FMI 3.0 co-simulation FMU, made
with pythonfmu3, for target-rt --controller-fmu (an FMI 3.0 exporter this project did not
write). Same law, variable names and parameters:

    tau = K (theta_ref - theta) + D (omega_ref - omega) - G sin(theta),  |tau| <= tau_max

Build: pythonfmu3 build -f impedance_controller3.py -d <out dir>
       (gives ImpedanceController3.fmu)
"""
import math

from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64

AXES = ("x", "y")


class ImpedanceController3(Fmi3Slave):
    author = "hil-rig"
    description = "Joint impedance controller (the rig's built-in law), FMI 3.0"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.stiffness = 200.0     # N m/rad
        self.damping = 20.0        # N m s/rad
        self.gravity_ff = 10.59 * 1.02  # N m, target-rt's nominal G (upright: tau_g = -G sin(theta))
        self.torque_limit = 100.0  # N m
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        for name in ("stiffness", "damping"):
            self.register_variable(Float64(name, causality=Fmi3Causality.parameter,
                                           variability=Fmi3Variability.tunable))
        for name in ("gravity_ff", "torque_limit"):
            self.register_variable(Float64(name, causality=Fmi3Causality.parameter,
                                           variability=Fmi3Variability.fixed))
        for a in AXES:
            for s in ("theta", "omega", "theta_ref", "omega_ref"):
                setattr(self, f"{a}_{s}", 0.0)
                self.register_variable(Float64(f"{a}_{s}", causality=Fmi3Causality.input))
            setattr(self, f"{a}_tau", 0.0)
            self.register_variable(Float64(f"{a}_tau", causality=Fmi3Causality.output))

    def do_step(self, current_time, step_size):
        for a in AXES:
            theta = getattr(self, f"{a}_theta")
            tau = (self.stiffness * (getattr(self, f"{a}_theta_ref") - theta)
                   + self.damping * (getattr(self, f"{a}_omega_ref") - getattr(self, f"{a}_omega"))
                   - self.gravity_ff * math.sin(theta))  # holding torque: tau_g = -G sin
            lim = abs(self.torque_limit)
            setattr(self, f"{a}_tau", min(max(tau, -lim), lim))
        self.time = current_time + step_size
        return True
