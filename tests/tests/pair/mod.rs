//! target-rt's master and application wired to plant-emulator's emulator through their
//! outboxes, on one thread, no bus, no clock (the pattern of tests/benches/cycle_cost.rs),
//! for the adaptation's allocation test and its cost bench. Allocates only outside the
//! master's and the application's calls (the queues are preallocated).

use std::collections::VecDeque;

use plant_emulator::drive::DriveParams;
use plant_emulator::emulator::Emulator;
use rig_can::{CanFrame, Outbox};
use rig_physics::{Rig, RigParams};
use target_rt::app::RigApp;
use target_rt::master::{Master, Phase};
use target_rt::reference::Reference;
use target_rt::runner::{CycleApp, Mode};
use target_rt::RunOptions;

/// What `target-rt experiment friction-id` identified on the default plant.
const IDENTIFIED: &str = include_str!("../../../examples/bench-tests/data/friction-model-x.json");

pub struct Pair {
    pub master: Master,
    pub app: RigApp,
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
    /// Lockstep, both axes on an 8 s sine of 0.25 rad (a reversal every 4 s), the identified
    /// friction model, the adaptation on or off.
    pub fn new(adapt: bool) -> Self {
        let url = "udp://239.74.163.2:43113".parse().expect("url");
        let mut opts = RunOptions::new(url);
        opts.mode = Mode::Lockstep;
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
        let mut to_master = VecDeque::with_capacity(1024);
        to_master.extend(out.iter().copied());
        Self {
            master,
            app,
            emu,
            to_plant: VecDeque::with_capacity(1024),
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

    /// One whole cycle: master, plant, master and application.
    pub fn cycle(&mut self) {
        let now = self.master_begin();
        self.plant();
        self.master_end(now);
    }

    /// The master's first part, as target-rt's runner orders it: the drain before SYNC,
    /// begin_cycle. Returns its time.
    pub fn master_begin(&mut self) -> u64 {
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

    /// The master's second part (the feedback, end_cycle) and the application step.
    pub fn master_end(&mut self, now_us: u64) {
        let bringup = self.bringup();
        self.feed_master(now_us);
        self.master.end_cycle(now_us);
        if !bringup {
            self.app_step();
        }
    }

    /// The application step alone (after `master_end_without_app`).
    pub fn app_step(&mut self) {
        let t_s = self.k as f64 * self.period_us as f64 * 1e-6;
        self.app.cycle_timing(0, 0);
        self.app.step(self.k, t_s, &mut self.master);
        self.k += 1;
    }

    /// [`Self::master_end`] without the application step (the bench times that alone).
    pub fn master_end_without_app(&mut self, now_us: u64) {
        self.feed_master(now_us);
        self.master.end_cycle(now_us);
    }

    /// The plant's part: every frame the master sent (a SYNC advances the physics one
    /// period), then its periodic work.
    pub fn plant(&mut self) {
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
