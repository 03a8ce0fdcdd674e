//! Per-cycle compute cost of both sides, without any bus or clock (`cargo bench -p rig-tests
//! --bench cycle_cost`): target-rt's master plus its application (joint controller, the
//! disturbance / reaction-torque estimator and the momentum observer, all on every axis) and
//! plant-emulator's emulator (physics, drives, force sensor, instruments). The two are wired
//! through their outboxes as in tests/tests/harness.rs, brought up to OPERATION ENABLED, then
//! timed cycle by cycle in the run phase while following the default reference. Prints p50,
//! p99, p99.9 and max per side, so that a regression in either shows up as a number.
//!
//! Args (after `--`): CYCLES (default 20000).

use std::collections::VecDeque;
use std::time::Instant;

use plant_emulator::drive::DriveParams;
use plant_emulator::emulator::Emulator;
use rig_can::{CanFrame, Outbox};
use rig_physics::{Rig, RigParams};
use target_rt::app::RigApp;
use target_rt::master::{Master, Phase};
use target_rt::runner::{CycleApp, Mode};
use target_rt::RunOptions;

struct Pair {
    master: Master,
    app: RigApp,
    emu: Emulator,
    to_plant: VecDeque<CanFrame>,
    to_master: VecDeque<CanFrame>,
    out: Outbox,
    period_us: u64,
    k: u64,
    base_us: u64,
    bringup_us: u64,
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
        Self {
            master,
            app,
            emu,
            to_plant: VecDeque::with_capacity(256),
            to_master,
            out: Outbox::default(),
            period_us: opts.period_us,
            k: 0,
            base_us: 0,
            bringup_us: 0,
        }
    }

    fn bringup(&self) -> bool {
        matches!(self.master.phase(), Phase::WaitBoot | Phase::Configure)
    }

    // The master's part of one cycle, as target-rt's runner orders it: the drain before SYNC,
    // begin_cycle, the feedback, end_cycle, the application step.
    fn master_begin(&mut self) -> u64 {
        let bringup = self.bringup();
        let now_us = if bringup {
            self.bringup_us += 1_000;
            self.base_us = self.bringup_us;
            self.bringup_us
        } else {
            self.base_us + self.k * self.period_us
        };
        self.master.set_rx_late(true);
        self.feed_master(now_us);
        self.master.set_rx_late(false);
        self.out.clear();
        self.master.set_sync_enabled(!bringup);
        self.master.begin_cycle(now_us, &mut self.out);
        self.to_plant.extend(self.out.iter().copied());
        now_us
    }

    fn feed_master(&mut self, now_us: u64) {
        while let Some(f) = self.to_master.pop_front() {
            self.out.clear();
            self.master.on_frame(&f, now_us, &mut self.out);
            self.to_plant.extend(self.out.iter().copied());
        }
    }

    fn master_end(&mut self, now_us: u64, bringup: bool) {
        self.feed_master(now_us);
        self.master.end_cycle(now_us);
        if !bringup {
            let t_s = self.k as f64 * self.period_us as f64 * 1e-6;
            self.app.cycle_timing(0, 0);
            self.app.step(self.k, t_s, &mut self.master);
            self.k += 1;
        }
    }

    // The plant's part: every frame the master sent (a SYNC advances the physics one
    // period), then its periodic work.
    fn plant(&mut self) {
        let period_s = self.period_us as f64 * 1e-6;
        while let Some(f) = self.to_plant.pop_front() {
            self.out.clear();
            let t = self.emu.time_s();
            self.emu.on_frame(&f, t, Some(period_s), &mut self.out);
            self.to_master.extend(self.out.iter().copied());
        }
        self.out.clear();
        let t = self.emu.time_s();
        self.emu.poll(t, &mut self.out);
        self.to_master.extend(self.out.iter().copied());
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
        let bringup = p.bringup();
        let now = p.master_begin();
        p.plant();
        p.master_end(now, bringup);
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
        let now = p.master_begin();
        let t1 = Instant::now();
        p.plant();
        let t2 = Instant::now();
        p.master_end(now, false);
        let t3 = Instant::now();
        master_ns.push(((t1 - t0) + (t3 - t2)).as_nanos() as u64);
        plant_ns.push((t2 - t1).as_nanos() as u64);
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
