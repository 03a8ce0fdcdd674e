//! `target-rt`: runs the controller against the rig on a CAN bus (the built-in controllers;
//! a user's binary adds its own with `target_rt::main_with`, see docs/controllers.md).

fn main() {
    target_rt::main_with(target_rt::Registry::new())
}
