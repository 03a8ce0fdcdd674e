//! Per-cycle compute cost of both sides, without any bus or clock (`cargo bench -p rig-tests
//! --bench cycle_cost`): target-rt's master plus its application (joint controller, the
//! disturbance / reaction-torque estimator and the momentum observer, all on every axis) and
//! plant-emulator's emulator (physics, drives, force sensor, instruments). The master runs
//! through target-rt's cycle driver (`target_rt::cycle`, the runner's order) against the
//! emulator on an in-memory bus and a mock clock, brought up to OPERATION ENABLED, then
//! timed cycle by cycle in the run phase while following the default reference. Prints p50,
//! p99, p99.9 and max per side, so that a regression in either shows up as a number.
//!
//! Args (after `--`): CYCLES (default 20000).

use std::collections::VecDeque;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use plant_emulator::drive::DriveParams;
use plant_emulator::emulator::Emulator;
use rig_can::{CanFrame, Outbox};
use rig_physics::{Rig, RigParams};
use target_rt::app::RigApp;
use target_rt::cycle::{CycleBus, CycleDriver, CycleIo, FeedbackWait, MockClock, Nanos, Received};
use target_rt::master::{Master, Phase};
use target_rt::runner::{CycleTelemetry, LoopConfig, Mode};
use target_rt::RunOptions;

// The emulator on an in-memory bus: the plant takes what the master sent once per cycle (a
// SYNC advances the physics one period), then its periodic work; the time it takes is
// measured so that the master's share is the cycle's rest.
struct PlantBus {
    emu: Emulator,
    to_plant: VecDeque<CanFrame>,
    to_master: VecDeque<CanFrame>,
    out: Outbox,
    period_s: f64,
    pumped: bool,
    plant_ns: u64,
}

impl PlantBus {
    fn plant(&mut self) {
        let t0 = Instant::now();
        while let Some(f) = self.to_plant.pop_front() {
            self.out.clear();
            let t = self.emu.time_s();
            self.emu.on_frame(&f, t, Some(self.period_s), &mut self.out);
            self.to_master.extend(self.out.iter().copied());
        }
        self.out.clear();
        let t = self.emu.time_s();
        self.emu.poll(t, &mut self.out);
        self.to_master.extend(self.out.iter().copied());
        self.plant_ns += t0.elapsed().as_nanos() as u64;
    }
}

impl CycleBus for PlantBus {
    fn poll(&mut self) -> Received {
        self.to_master
            .pop_front()
            .map_or(Received::Nothing, Received::Frame)
    }
    fn recv_timeout(&mut self, _timeout: Nanos) -> Received {
        if self.to_master.is_empty() && !self.pumped {
            self.pumped = true;
            self.plant();
        }
        self.to_master
            .pop_front()
            .map_or(Received::Ended, Received::Frame)
    }
    fn send(&mut self, out: &Outbox) -> u64 {
        self.to_plant.extend(out.iter().copied());
        0
    }
}

struct Pair {
    master: Master,
    app: RigApp,
    bus: PlantBus,
    driver: CycleDriver,
    clock: MockClock,
    cfg: LoopConfig,
    telemetry: CycleTelemetry,
}

impl Pair {
    fn new() -> Self {
        let url = "udp://239.74.163.2:43113".parse().expect("url");
        let mut opts = RunOptions::new(url);
        opts.mode = Mode::Lockstep;
        let cfg =
            target_rt::master_config(&opts, opts.params.feedback_loss_cycles, &opts.params.safety);
        let master = Master::new(cfg).expect("master");
        let app = RigApp::new(opts.params.clone(), opts.axes, None).expect("app");
        let params = RigParams::default();
        let rig = Rig::new(params.clone()).expect("rig");
        let mut emu = Emulator::with_rig(rig, &DriveParams::for_rig(&params), true).expect("emu");
        emu.set_timing(true, opts.period_us as u32);
        let mut out = Outbox::default();
        emu.boot(0, &mut out);
        let to_master = out.iter().copied().collect();
        let mut cfg = target_rt::loop_config(&opts, &opts.params.safety);
        // Timed cycle by cycle, not bounded by the run's cycle count.
        cfg.max_cycles = None;
        let clock = MockClock::new(0);
        Self {
            master,
            app,
            bus: PlantBus {
                emu,
                to_plant: VecDeque::with_capacity(256),
                to_master,
                out: Outbox::default(),
                period_s: opts.period_us as f64 * 1e-6,
                pumped: false,
                plant_ns: 0,
            },
            driver: CycleDriver::new(&clock, FeedbackWait::UntilQuiet),
            clock,
            cfg,
            telemetry: CycleTelemetry::new(),
        }
    }

    // One cycle through target-rt's cycle driver (the runner's order); returns the
    // nanoseconds the plant took in it.
    fn cycle(&mut self) -> u64 {
        let bringup = matches!(self.master.phase(), Phase::WaitBoot | Phase::Configure);
        self.bus.pumped = false;
        self.bus.plant_ns = 0;
        let stop = AtomicBool::new(false);
        self.driver.cycle(
            &mut CycleIo {
                bus: &mut self.bus,
                clock: &self.clock,
                master: &mut self.master,
                app: &mut self.app,
                stop: &stop,
                telemetry: &self.telemetry,
            },
            &self.cfg,
            true,
        );
        if bringup {
            // The runner's 1 ms bring-up window.
            self.clock.advance(1_000_000);
        }
        self.bus.plant_ns
    }
}

fn report(name: &str, ns: &mut [u64]) {
    ns.sort_unstable();
    let q =
        |p: f64| ns[((p * ns.len() as f64).ceil() as usize).clamp(1, ns.len()) - 1] as f64 / 1e3;
    println!(
        "{name:44} p50 {:7.2} us  p99 {:7.2} us  p99.9 {:7.2} us  max {:8.2} us  ({} cycles)",
        q(0.5),
        q(0.99),
        q(0.999),
        *ns.last().unwrap_or(&0) as f64 / 1e3,
        ns.len()
    );
}

fn main() {
    let cycles: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(20_000);
    let mut p = Pair::new();
    // Bring-up to the run phase (bounded).
    for _ in 0..20_000 {
        if p.master.phase() == Phase::Run {
            break;
        }
        p.cycle();
    }
    assert_eq!(
        p.master.phase(),
        Phase::Run,
        "the pair did not reach the run phase"
    );
    let mut master_ns = Vec::with_capacity(cycles);
    let mut plant_ns = Vec::with_capacity(cycles);
    for _ in 0..cycles {
        let t0 = Instant::now();
        let plant = p.cycle();
        let total = t0.elapsed().as_nanos() as u64;
        master_ns.push(total.saturating_sub(plant));
        plant_ns.push(plant);
        assert_eq!(
            p.master.phase(),
            Phase::Run,
            "the run stopped: {:?}",
            p.master.stop_reason()
        );
    }
    println!(
        "per-cycle compute cost, two axes + force sensor, no bus (both sides on this thread):"
    );
    report(
        "target-rt: master + application (3 observers)",
        &mut master_ns,
    );
    report("plant-emulator: physics, drives, sensor", &mut plant_ns);
}
