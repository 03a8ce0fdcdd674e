"""tunable_plant.py as an FMI 3.0 co-simulation FMU (pythonfmu3): the same two levers, law,
variable names, parameters and mapping (tunable_plant.json), to test a plant FMU's
parameters by name over FMI 3.0 (Float64, Int32, Boolean). Units, min and max come from the
declared types that scripts/fmu/build_test_fmus.sh inserts (pythonfmu3 writes no
TypeDefinitions).

Build: pythonfmu3 build -f tunable_plant3.py -d <out dir>   (gives TunablePlant3.fmu)
"""
import math

from pythonfmu3 import Boolean, Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64, Int32

AXES = ("X", "Y")

# name, start, declared type, variability, description
PARAMS = [
    ("inertia", 1.017, "Inertia", "tunable", "Joint inertia J"),
    ("damping", 3.0, "Damping", "tunable", "Viscous friction B"),
    ("gravity", 9.80665, "Gravity", "tunable", "Gravity g"),
    ("mass_length", 1.08, "MassLength", "tunable", "Mass times centre-of-mass distance"),
    ("tau_offset", 0.0, "Offset", "tunable", "Constant torque on every joint"),
    ("theta0", 0.0, "Angle", "fixed", "Joint angle at the start"),
]


class TunablePlant3(Fmi3Slave):
    author = "hil-rig"
    description = "Two levers under gravity with seven tunable parameters, FMI 3.0"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.values = {}
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        for name, start, ty, var, descr in PARAMS:
            self.values[name] = start
            self.register_variable(Float64(
                name, start=start, causality=Fmi3Causality.parameter,
                variability=Fmi3Variability[var], declared_type=ty, description=descr,
                getter=lambda n=name: self.values[n],
                setter=lambda v, n=name: self.values.__setitem__(n, v)))
        self.friction_pct = 100
        self.register_variable(Int32("friction_pct", start=100, causality=Fmi3Causality.parameter,
                                     variability=Fmi3Variability.tunable, declared_type="Percent",
                                     description="Scale of the damping (percent)"))
        self.gravity_on = True
        self.register_variable(Boolean("gravity_on", start=True,
                                       causality=Fmi3Causality.parameter,
                                       variability=Fmi3Variability.tunable,
                                       description="Gravity acts on the levers"))
        self.state = {}
        for a in AXES:
            for s in ("theta", "omega", "alpha"):
                self.state[f"{a}.{s}"] = 0.0
                self.register_variable(Float64(f"{a}.{s}", causality=Fmi3Causality.output,
                                               getter=lambda k=f"{a}.{s}": self.state[k]))
            self.state[f"{a}.tau"] = 0.0
            self.register_variable(Float64(f"{a}.tau", causality=Fmi3Causality.input,
                                           getter=lambda k=f"{a}.tau": self.state[k],
                                           setter=lambda v, k=f"{a}.tau": self.state.__setitem__(k, v)))
            self.state[f"{a}.brake"] = False
            self.register_variable(Boolean(f"{a}.brake", causality=Fmi3Causality.input,
                                           variability=Fmi3Variability.discrete,
                                           getter=lambda k=f"{a}.brake": self.state[k],
                                           setter=lambda v, k=f"{a}.brake": self.state.__setitem__(k, v)))

    def exit_initialization_mode(self):
        for a in AXES:
            self.state[f"{a}.theta"] = self.values["theta0"]

    def do_step(self, current_time, step_size):
        p = self.values
        st = self.state
        b = p["damping"] * self.friction_pct / 100.0
        g = p["mass_length"] * p["gravity"] if self.gravity_on else 0.0
        for a in AXES:
            theta, omega = st[f"{a}.theta"], st[f"{a}.omega"]
            if st[f"{a}.brake"]:
                st[f"{a}.omega"] = 0.0
                st[f"{a}.alpha"] = 0.0
                continue
            alpha = (st[f"{a}.tau"] + p["tau_offset"] - b * omega - g * math.sin(theta)) / p["inertia"]
            omega = omega + step_size * alpha
            st[f"{a}.alpha"] = alpha
            st[f"{a}.omega"] = omega
            st[f"{a}.theta"] = theta + step_size * omega
        self.time = current_time + step_size
        return True
