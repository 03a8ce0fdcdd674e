"""Two levers under gravity with tunable parameters, as an FMI 2.0 co-simulation FMU
(pythonfmu): the test FMU of a plant FMU's parameters by name (plant-emulator's `fmu.<name>`,
docs/fmu.md). Per axis (X, Y), over one communication step h (semi-implicit Euler):

    alpha = (tau + tau_offset - (friction_pct / 100) damping omega
             - [gravity_on] mass_length gravity sin(theta)) / inertia
    omega <- omega + h alpha,   theta <- theta + h omega

The outputs after a step are theta, omega and the alpha of that step, so a host can check
each step against the law with the parameters in force. While the Boolean input `X.brake`
is true a step ends at rest (omega = alpha = 0, theta held): the holding brake.

Tunable: inertia, damping, gravity, mass_length, tau_offset (Real), friction_pct (Integer),
gravity_on (Boolean). Fixed: theta0 (the start angle). The defaults are the rig's joint
(J = 1.017 kg m2, B = 3 N m s/rad, m l = 1.08 kg m). Units, min and max are written on the
Real / Integer elements (pythonfmu has no such arguments; `Attrs` adds them), the UnitDefinitions by
scripts/fmu/build_test_fmus.sh.

Build: pythonfmu build -f tunable_plant.py -d <out dir>   (gives TunablePlant.fmu)
"""
import math

from pythonfmu import (Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability,
                       Integer, Real)

AXES = ("X", "Y")

# name, start, unit, min, max, variability, description
PARAMS = [
    ("inertia", 1.017, "kg.m2", 0.01, 10.0, "tunable", "Joint inertia J"),
    ("damping", 3.0, "N.m.s/rad", 0.0, 50.0, "tunable", "Viscous friction B"),
    ("gravity", 9.80665, "m/s2", 0.0, 20.0, "tunable", "Gravity g"),
    ("mass_length", 1.08, "kg.m", 0.0, 10.0, "tunable", "Mass times centre-of-mass distance"),
    ("tau_offset", 0.0, "N.m", -20.0, 20.0, "tunable", "Constant torque on every joint"),
    ("theta0", 0.0, "rad", -1.0, 1.0, "fixed", "Joint angle at the start"),
]


class Attrs:
    """Writes unit, min and max on the type element (FMI 2.0 attributes)."""

    def __init__(self, name, unit=None, min=None, max=None, **kwargs):
        super().__init__(name, **kwargs)
        self.extra = {"unit": unit, "min": min, "max": max}

    def to_xml(self):
        parent = super().to_xml()
        elem = parent[0]
        for k, v in self.extra.items():
            if v is not None:
                elem.set(k, v if isinstance(v, str) else f"{v:.16g}")
        return parent


class RealP(Attrs, Real):
    pass


class IntegerP(Attrs, Integer):
    pass


class TunablePlant(Fmi2Slave):
    author = "hil-rig"
    description = "Two levers under gravity with seven tunable parameters, FMI 2.0"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.values = {}
        for name, start, unit, lo, hi, var, descr in PARAMS:
            self.values[name] = start
            self.register_variable(RealP(
                name, start=start, unit=unit, min=lo, max=hi,
                causality=Fmi2Causality.parameter, variability=Fmi2Variability[var],
                description=descr,
                getter=lambda n=name: self.values[n],
                setter=lambda v, n=name: self.values.__setitem__(n, v)))
        self.friction_pct = 100
        self.register_variable(IntegerP("friction_pct", start=100, min=0, max=200,
                                       causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.tunable,
                                       description="Scale of the damping (percent)"))
        self.gravity_on = True
        self.register_variable(Boolean("gravity_on", start=True,
                                       causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.tunable,
                                       description="Gravity acts on the levers"))
        self.started = False
        for a in AXES:
            for s in ("theta", "omega", "alpha"):
                setattr(self, f"{a}_{s}", 0.0)
                self.register_variable(Real(f"{a}.{s}", causality=Fmi2Causality.output,
                                            initial=Fmi2Initial.exact,
                                            getter=lambda a=a, s=s: getattr(self, f"{a}_{s}")))
            setattr(self, f"{a}_tau", 0.0)
            self.register_variable(Real(f"{a}.tau", causality=Fmi2Causality.input,
                                        getter=lambda a=a: getattr(self, f"{a}_tau"),
                                        setter=lambda v, a=a: setattr(self, f"{a}_tau", v)))
            setattr(self, f"{a}_brake", False)
            self.register_variable(Boolean(f"{a}.brake", causality=Fmi2Causality.input,
                                           variability=Fmi2Variability.discrete,
                                           getter=lambda a=a: getattr(self, f"{a}_brake"),
                                           setter=lambda v, a=a: setattr(self, f"{a}_brake", v)))

    def exit_initialization_mode(self):
        for a in AXES:
            setattr(self, f"{a}_theta", self.values["theta0"])

    def do_step(self, current_time, step_size):
        p = self.values
        b = p["damping"] * self.friction_pct / 100.0
        g = p["mass_length"] * p["gravity"] if self.gravity_on else 0.0
        for a in AXES:
            theta = getattr(self, f"{a}_theta")
            omega = getattr(self, f"{a}_omega")
            if getattr(self, f"{a}_brake"):
                setattr(self, f"{a}_omega", 0.0)
                setattr(self, f"{a}_alpha", 0.0)
                continue
            alpha = (getattr(self, f"{a}_tau") + p["tau_offset"] - b * omega
                     - g * math.sin(theta)) / p["inertia"]
            omega = omega + step_size * alpha
            setattr(self, f"{a}_alpha", alpha)
            setattr(self, f"{a}_omega", omega)
            setattr(self, f"{a}_theta", theta + step_size * omega)
        return True
