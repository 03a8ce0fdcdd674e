//! target-rt's master and application through target-rt's cycle driver
//! (`target_rt::cycle::CycleDriver`, the runner's order) against plant-emulator's emulator on
//! an in-memory bus and a mock clock, on one thread: the in-process pair of the cycle-cost
//! bench (`tests/benches/cycle_cost.rs`) and the adaptation's allocation test and cost bench
//! (`adaptive_cycle_alloc.rs`). The queues are preallocated; the plant's part of a cycle can
//! be left out of a per-thread allocation count through [`PlantBus::around_plant`].

#![allow(dead_code)] // each test target uses a part of it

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
use target_rt::reference::Reference;
use target_rt::runner::{CycleApp, CycleTelemetry, LoopConfig, Mode};
use target_rt::RunOptions;

/// What `target-rt experiment friction-id` identified on the default plant.
const IDENTIFIED: &str = include_str!("../../../examples/bench-tests/data/friction-model-x.json");

/// The emulator on an in-memory bus: the plant takes what the master sent once per cycle (a
/// SYNC advances the physics one period), then its periodic work; the time it takes is
/// measured so that the master's share is the cycle's rest.
pub struct PlantBus {
    emu: Emulator,
    to_plant: VecDeque<CanFrame>,
    to_master: VecDeque<CanFrame>,
    out: Outbox,
    period_s: f64,
    pumped: bool,
    /// Nanoseconds the plant took in the last cycle.
    pub plant_ns: u64,
    /// Called with `true` before and `false` after the plant's part of a cycle (e.g. to pause
    /// a per-thread allocation count that should cover target-rt alone).
    pub around_plant: fn(bool),
}

impl PlantBus {
    fn plant(&mut self) {
        (self.around_plant)(true);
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
        (self.around_plant)(false);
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

/// target-rt's application with its step timed (the adapter's cost bench times it alone).
pub struct TimedApp {
    pub inner: RigApp,
    /// Nanoseconds of the last [`CycleApp::step`].
    pub step_ns: u64,
}

impl CycleApp for TimedApp {
    fn start(&mut self, master: &mut Master) {
        self.inner.start(master);
    }
    fn cycle_timing(&mut self, deadline_ns: u64, wake_latency_ns: u64) {
        self.inner.cycle_timing(deadline_ns, wake_latency_ns);
    }
    fn step(&mut self, cycle: u64, t_s: f64, master: &mut Master) {
        let t0 = Instant::now();
        self.inner.step(cycle, t_s, master);
        self.step_ns = t0.elapsed().as_nanos() as u64;
    }
    fn stop(&mut self, master: &mut Master) {
        self.inner.stop(master);
    }
    fn request_flush(&mut self) {
        self.inner.request_flush();
    }
    fn flushed(&self) -> bool {
        self.inner.flushed()
    }
}

pub struct Pair {
    pub master: Master,
    pub app: TimedApp,
    pub bus: PlantBus,
    driver: CycleDriver,
    clock: MockClock,
    cfg: LoopConfig,
    telemetry: CycleTelemetry,
}

impl Pair {
    /// Lockstep, both axes on an 8 s sine of 0.25 rad (a reversal every 4 s), the identified
    /// friction model, the adaptation (with its reversal pairs) on or off.
    pub fn new(adapt: bool) -> Self {
        let mut opts = Self::lockstep_options();
        opts.params.friction = serde_json::from_str(IDENTIFIED).expect("the model file");
        opts.params.adapt.enabled = adapt;
        opts.params.adapt.reversal_pairs = adapt;
        opts.params.references = vec![
            Reference::Sine {
                amplitude: 0.25,
                period_s: 8.0,
                hold_after_s: f64::INFINITY,
            };
            opts.axes
        ];
        Self::with_options(&opts)
    }

    /// target-rt's defaults in lockstep (what the cycle-cost bench runs).
    pub fn lockstep_options() -> RunOptions {
        let url = "udp://239.74.163.2:43113".parse().expect("url");
        let mut opts = RunOptions::new(url);
        opts.mode = Mode::Lockstep;
        opts
    }

    /// The pair for `opts` against the default plant.
    pub fn with_options(opts: &RunOptions) -> Self {
        let cfg =
            target_rt::master_config(opts, opts.params.feedback_loss_cycles, &opts.params.safety);
        let master = Master::new(cfg).expect("master");
        let app = RigApp::new(opts.params.clone(), opts.axes, None).expect("app");
        let params = RigParams::default();
        let rig = Rig::new(params.clone()).expect("rig");
        let mut emu = Emulator::with_rig(rig, &DriveParams::for_rig(&params), true).expect("emu");
        emu.set_timing(true, opts.period_us as u32);
        let mut out = Outbox::default();
        emu.boot(0, &mut out);
        let mut to_master = VecDeque::with_capacity(1024);
        to_master.extend(out.iter().copied());
        let mut cfg = target_rt::loop_config(opts, &opts.params.safety);
        // Stepped cycle by cycle, not bounded by the run's cycle count.
        cfg.max_cycles = None;
        let clock = MockClock::new(0);
        Self {
            master,
            app: TimedApp {
                inner: app,
                step_ns: 0,
            },
            bus: PlantBus {
                emu,
                to_plant: VecDeque::with_capacity(1024),
                to_master,
                out: Outbox::default(),
                period_s: opts.period_us as f64 * 1e-6,
                pumped: false,
                plant_ns: 0,
                around_plant: |_| {},
            },
            driver: CycleDriver::new(&clock, FeedbackWait::UntilQuiet),
            clock,
            cfg,
            telemetry: CycleTelemetry::new(),
        }
    }

    /// Cycles until the run phase (bounded; panics if not reached).
    pub fn run_to_run_phase(&mut self) {
        for _ in 0..20_000 {
            if self.master.phase() == Phase::Run {
                return;
            }
            self.cycle();
        }
        panic!("the pair did not reach the run phase");
    }

    /// One cycle through target-rt's cycle driver (the runner's order); returns the
    /// nanoseconds the plant took in it.
    pub fn cycle(&mut self) -> u64 {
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
