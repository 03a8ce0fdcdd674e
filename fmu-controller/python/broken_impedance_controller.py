"""A deliberately broken variant of impedance_controller.py, for the bench tests' negative
check (tests/python/test_bench_client.py): the position error has the wrong sign

    tau = K (theta - theta_ref) + D (omega_ref - omega) + G sin(theta)

the classic sign slip of a hand-written law. The acceptance suite
(examples/bench-tests/controller_acceptance.toml) must fail it, naming the first violation.

Build (the base class is bundled as a project file):
    pythonfmu build -f broken_impedance_controller.py impedance_controller.py -d <out dir>
(gives BrokenImpedanceController.fmu; pythonfmu takes the most derived class.)
"""
from impedance_controller import AXES, ImpedanceController


class BrokenImpedanceController(ImpedanceController):
    description = "Joint impedance controller with the position error's sign flipped (a test fixture)"

    def do_step(self, current_time, step_size):
        if not super().do_step(current_time, step_size):
            return False
        # Undo the law's K term and add it back with the wrong sign, before the limit.
        for a in AXES:
            e = getattr(self, f"{a}_theta_ref") - getattr(self, f"{a}_theta")
            tau = getattr(self, f"{a}_tau") - 2.0 * self.stiffness * e
            lim = abs(self.torque_limit)
            setattr(self, f"{a}_tau", min(max(tau, -lim), lim))
        return True
