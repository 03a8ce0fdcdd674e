//! A deterministic in-process harness: target-rt's [`Master`] and its application
//! ([`RigApp`]) against plant-emulator's [`Emulator`], wired through their outboxes, with a
//! hand-driven clock (after quinn-proto's `tests/util.rs` `Pair`). No sockets, no threads, no
//! wall clock: the same inputs give the same frames, the same truth and the same stop cycle.
//!
//! # What one [`Pair::step`] is
//!
//! One cycle of target-rt's cycle driver (`target_rt::cycle::CycleDriver`, the order
//! `runner::run_loop` runs) in lockstep mode, on a hand-driven [`MockClock`] and an
//! in-memory bus (`Link`) with [`FeedbackWait::UntilQuiet`]:
//!
//! 1. time: bring-up (`WaitBoot`, `Configure`) runs on the clock, advanced
//!    [`BRINGUP_STEP_US`] per step (the runner's 1 ms bring-up window) with SYNC off, so the
//!    plant's clock stands still; from NMT start on `now_us = base + k * T`;
//! 2. the drain before SYNC: frames already waiting for the master go in as
//!    `Arrival::Late`;
//! 3. `begin_cycle` (RPDOs, SYNC, heartbeat, SDO / NMT requests) -> every frame to the
//!    emulator in order (`on_frame(f, emu.time_s(), Some(T))`, a SYNC advances the plant by
//!    exactly T), then `emu.poll(emu.time_s())`, then the emulator's frames back to the master,
//!    the master's answers to the emulator, ... until the bus is quiet (a fast plant inside the
//!    feedback window);
//! 4. `end_cycle`, then (outside bring-up) `app.cycle_timing(0, 0)` and `app.step(k, t, ..)`;
//! 5. the runner's end conditions: a pending stop request (`StopFlag`), an immediate disable,
//!    the cycle bound, then the wind-down after the stop settled (`wind_down_cycles`, bounded
//!    by `quick_stop_cycles_cap`); when the driver says the loop is done, [`Pair::finished`]
//!    is set and later steps only tick the plant on its own clock (target-rt has exited).
//!
//! Frames are filtered where they enter the bus ([`Pair::filter_to_plant`],
//! [`Pair::filter_to_master`]: pass, drop, duplicate, replace (corrupt) or hold to the next
//! cycle); [`Pair::inject`] puts a foreign frame on the bus (both sides receive it, as on a
//! real CAN bus), [`Pair::inject_to_plant`] / [`Pair::inject_to_master`] towards one side. [`Pair::stall_master`] lets the plant run N periods on its own clock
//! (`servo_tick` + `poll`, as a realtime plant does) while the master sleeps; with
//! [`Pair::realtime_stall_budget`] set the harness applies the runner's realtime stall check
//! at the wake (`CycleStall`). [`Pair::step_without_sync`] runs a master cycle with SYNC off
//! while the plant ticks on its own clock. [`Pair::kill_master`] stops calling the master;
//! every later step is a plant tick.
//!
//! A [`Snapshot`] per step (master phase, stop reason, feedback; the plant's truth) goes into
//! a trace allocated up front, so the run phase can be checked with the counting allocator
//! ([`alloc`]) armed: it counts allocations per thread and per side (harness, target, plant).
//!
//! # Adding a case
//!
//! Build a [`Pair::new`] (or `running(n)` for a pair `n` cycles into the run phase), install
//! filters or set [`Pair::stop_request`], then `finish_and_settle` (runs until the runner
//! would exit, then the plant alone until every axis is safe, asserting it) and
//! `expect_stop(reason, At::Run(n) | At::Enable(n) | At::Abs(n), settle_ticks)`. Count stop
//! cycles from a phase entry ([`Pair::entered`]) so that a change of the bring-up's SDO list
//! moves only the bring-up cases. Everything is exact: the harness is deterministic.

use std::alloc::{GlobalAlloc, Layout, System};
use std::collections::VecDeque;

use plant_emulator::drive::DriveParams;
use plant_emulator::emulator::{Emulator, SyncTruth};
use rig_can::{CanFrame, Outbox};
use rig_physics::{Rig, RigParams};
use target_rt::app::RigApp;
use target_rt::cycle::{
    CycleBus, CycleDriver, CycleEnd, CycleIo, FeedbackWait, MockClock, Nanos, Received,
};
use target_rt::master::{AxisFeedback, ConfigItem, Master, MasterConfig, Phase, StopReason};
use target_rt::runner::{CycleApp, CycleTelemetry, LoopConfig, StopFlag};
use target_rt::RunOptions;

// ---------------------------------------------------------------------------------------------
// Counting allocator
// ---------------------------------------------------------------------------------------------

/// Allocation counting per thread, per side, while armed.
pub mod alloc {
    use std::cell::Cell;

    /// Who is running when an allocation happens.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum Side {
        /// The harness itself (the bus, filters, bookkeeping).
        Harness = 0,
        /// target-rt's master and application.
        Target = 1,
        /// plant-emulator's emulator.
        Plant = 2,
    }

    thread_local! {
        static ARMED: Cell<bool> = const { Cell::new(false) };
        static SIDE: Cell<usize> = const { Cell::new(0) };
        static ALLOCS: [Cell<u64>; 3] = const { [Cell::new(0), Cell::new(0), Cell::new(0)] };
        static FREES: [Cell<u64>; 3] = const { [Cell::new(0), Cell::new(0), Cell::new(0)] };
    }

    /// Counts of one armed interval: allocations (alloc, alloc_zeroed, realloc) and
    /// deallocations, per [`Side`].
    #[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
    pub struct Counts {
        /// Allocations, indexed by `Side as usize`.
        pub allocs: [u64; 3],
        /// Deallocations, indexed by `Side as usize`.
        pub frees: [u64; 3],
    }

    impl Counts {
        /// Allocations plus deallocations of `side`.
        pub fn of(&self, side: Side) -> u64 {
            self.allocs[side as usize] + self.frees[side as usize]
        }
    }

    pub(crate) fn note(free: bool) {
        // `try_with`: never panic in the allocator (thread teardown).
        let _ = ARMED.try_with(|a| {
            if a.get() {
                let s = SIDE.with(Cell::get);
                let table = if free { &FREES } else { &ALLOCS };
                table.with(|c| c[s].set(c[s].get() + 1));
            }
        });
    }

    /// Zeroes this thread's counters and starts counting.
    pub fn arm() {
        for t in [&ALLOCS, &FREES] {
            t.with(|c| c.iter().for_each(|x| x.set(0)));
        }
        ARMED.with(|a| a.set(true));
    }

    /// Stops counting and returns this thread's counts since [`arm`].
    pub fn disarm() -> Counts {
        ARMED.with(|a| a.set(false));
        let mut c = Counts::default();
        ALLOCS.with(|a| (0..3).for_each(|i| c.allocs[i] = a[i].get()));
        FREES.with(|a| (0..3).for_each(|i| c.frees[i] = a[i].get()));
        c
    }

    /// Attributes what follows on this thread to `side`; returns the previous side.
    pub fn set_side(side: Side) -> Side {
        let prev = SIDE.with(|s| s.replace(side as usize));
        match prev {
            1 => Side::Target,
            2 => Side::Plant,
            _ => Side::Harness,
        }
    }
}

struct Counting;

// SAFETY: forwards to the system allocator; the bookkeeping touches only const-initialised
// thread-locals without destructors (no allocation, no re-entrancy).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        alloc::note(false);
        // SAFETY: the caller's `GlobalAlloc::alloc` contract (non-zero size) is passed on.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        alloc::note(false);
        // SAFETY: as for `alloc`.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        alloc::note(false);
        // SAFETY: `ptr` came from this allocator, i.e. from `System`, with `layout`; the
        // caller's contract on `new_size` is passed on.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        alloc::note(true);
        // SAFETY: `ptr` came from this allocator, i.e. from `System`, with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

// ---------------------------------------------------------------------------------------------
// The harness
// ---------------------------------------------------------------------------------------------

/// Bring-up step of the hand-driven clock (us): the runner's lockstep bring-up window (1 ms).
pub const BRINGUP_STEP_US: u64 = 1_000;
/// Frames the bus holds per direction (a full queue drops and counts, never grows).
pub const BUS_CAPACITY: usize = 512;
/// Rounds of plant <-> master exchange per cycle before the bus counts as stuck.
pub const MAX_ROUNDS: usize = 16;
/// OPERATION ENABLED in the statusword: `sw & 0x6F == 0x27`.
pub const OE_MASK: (u16, u16) = (0x6F, 0x27);

/// Direction of a frame on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dir {
    /// Sent by the master (or injected), on its way to the emulator.
    ToPlant,
    /// Sent by the emulator (or injected), on its way to the master.
    ToMaster,
}

/// What a filter does with a frame in flight.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fate {
    /// Delivered unchanged.
    Pass,
    /// Lost on the bus (counted in [`BusCounters::dropped`]).
    Drop,
    /// Delivered twice, back to back.
    Duplicate,
    /// Delivered instead of the original (a corrupted frame).
    Replace(CanFrame),
    /// Held back and delivered at the start of the next cycle (before its SYNC: late).
    Hold,
}

/// Where a frame is met by a filter.
#[derive(Debug, Clone, Copy)]
pub struct FrameCtx {
    /// Harness step (1-based, the step in progress).
    pub step: u64,
    /// Master cycles closed so far (`Master::cycle`).
    pub master_cycle: u64,
    /// The master's phase at that moment.
    pub phase: Phase,
    /// Which way the frame travels.
    pub dir: Dir,
}

/// A frame filter: must not allocate (it runs with the allocator armed).
pub type Filter = Box<dyn FnMut(&FrameCtx, &CanFrame) -> Fate>;

/// One step's state on both sides.
#[derive(Debug, Clone, Copy)]
pub struct Snapshot {
    /// Harness steps taken ([`Pair::steps`]).
    pub step: u64,
    /// False once the master is no longer called (killed, or the runner's loop ended).
    pub master_alive: bool,
    /// The master's phase.
    pub phase: Phase,
    /// Master cycles closed (`Master::cycle`).
    pub master_cycle: u64,
    /// Why the master stopped, once it has.
    pub stop_reason: Option<StopReason>,
    /// Counter of the last SYNC the master sent.
    pub sync_counter: u8,
    /// Feedback TPDOs that did not arrive within their cycle (`Master::missed_feedback`).
    pub missed_feedback: u64,
    /// Feedback TPDOs received after the next SYNC was due (`Master::late_feedback`).
    pub late_feedback: u64,
    /// The master's latest feedback per axis (X, Y), if any yet.
    pub feedback: [Option<AxisFeedback>; 2],
    /// The plant's truth after the step (last SYNC or own-clock tick).
    pub truth: SyncTruth,
    /// The emulator's clock (s).
    pub plant_time_s: f64,
}

/// Master cycle at which each phase was first seen (after `end_cycle` / the stop checks).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PhaseCycles {
    /// First cycle in `Configure`.
    pub configure: Option<u64>,
    /// First cycle in `Enable`.
    pub enable: Option<u64>,
    /// First cycle in `Run`.
    pub run: Option<u64>,
    /// First cycle in `Stopped`.
    pub stopped: Option<u64>,
}

/// Counters of the harness bus.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusCounters {
    /// Frames delivered to the emulator.
    pub to_plant: u64,
    /// Frames delivered to the master.
    pub to_master: u64,
    /// Frames a filter dropped ([`Fate::Drop`]).
    pub dropped: u64,
    /// Frames a filter duplicated ([`Fate::Duplicate`]).
    pub duplicated: u64,
    /// Frames a filter replaced ([`Fate::Replace`]).
    pub replaced: u64,
    /// Frames a filter held to the next cycle ([`Fate::Hold`]).
    pub held: u64,
    /// Frames lost to a full queue ([`BUS_CAPACITY`]).
    pub overflow: u64,
    /// Plant frames sent while the master was dead (nobody listens).
    pub unheard: u64,
    /// Cycles whose exchange did not go quiet within [`MAX_ROUNDS`].
    pub stuck: u64,
}

/// target-rt's master and application against plant-emulator's emulator.
pub struct Pair {
    /// target-rt's CANopen master.
    pub master: Master,
    /// target-rt's application (the controller).
    pub app: RigApp,
    /// plant-emulator's emulator (the drives and the rig).
    pub emu: Emulator,
    /// The runner's loop settings (period, wind-down, ...).
    pub loop_cfg: LoopConfig,
    /// The run options target-rt was given.
    pub opts: RunOptions,
    /// Steps taken (every call of [`Pair::step`] and every stalled plant tick).
    pub steps: u64,
    /// The runner's `k`: application cycles since bring-up.
    pub k: u64,
    /// Time of the last master cycle (us, the master's time base).
    pub now_us: u64,
    /// The runner's cycle protocol, driven against the in-memory bus.
    driver: CycleDriver,
    /// The runner's clock: stands still within a cycle, advances [`BRINGUP_STEP_US`] per
    /// bring-up step.
    clock: MockClock,
    telemetry: CycleTelemetry,
    /// Cycle period T (us).
    pub period_us: u64,
    q_plant: VecDeque<CanFrame>,
    q_master: VecDeque<CanFrame>,
    held_plant: VecDeque<CanFrame>,
    held_master: VecDeque<CanFrame>,
    /// Filter on frames to the emulator (`None`: all pass).
    pub filter_to_plant: Option<Filter>,
    /// Filter on frames to the master (`None`: all pass).
    pub filter_to_master: Option<Filter>,
    /// What the bus did so far.
    pub bus: BusCounters,
    /// A stop request polled at the end of each cycle (the runner's `StopFlag`).
    pub stop_request: Option<StopReason>,
    /// The runner's immediate disable (a second signal).
    pub immediate: bool,
    /// Realtime mirror: a wake later than this many periods stops with `CycleStall` (the
    /// runner's `stall_budget_periods`; `None`: lockstep, no check).
    pub realtime_stall_budget: Option<u32>,
    /// Realtime mirror: consecutive overruns that stop the run (`max_consecutive_overruns`).
    pub realtime_max_overruns: Option<u32>,
    pending_late_us: Option<u64>,
    overrun_next: u32,
    master_alive: bool,
    plant_booted: bool,
    /// The first frames the plant sent to a dead master (bounded).
    pub unheard_log: VecDeque<CanFrame>,
    /// Set when the runner would have left its loop (stop settled + wind-down).
    pub finished: bool,
    /// Step at which the master was first seen stopped.
    pub stopped_at_step: Option<u64>,
    /// Master cycle (`Master::cycle` after the `end_cycle` that entered it) at which each
    /// phase was entered: configure, enable, run, stopped.
    pub entered: PhaseCycles,
    trace: Vec<Snapshot>,
}

// By hand: the filters are closures, and the two sides are summed up by `snapshot`.
impl std::fmt::Debug for Pair {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pair")
            .field("snapshot", &self.snapshot())
            .field("k", &self.k)
            .field("now_us", &self.now_us)
            .field("bus", &self.bus)
            .field("finished", &self.finished)
            .finish_non_exhaustive()
    }
}

/// The emulator as plant-emulator's `main` builds it: the native rig with its drive
/// parameters taken from the rig's axes, the force sensor.
pub fn build_emulator(params: &RigParams) -> Emulator {
    let drive_params = DriveParams::for_rig(params);
    let rig = Rig::new(params.clone()).expect("rig parameters");
    Emulator::with_rig(rig, &drive_params, true).expect("emulator")
}

/// The master configuration as `target_rt::run` builds it from `opts`.
pub fn master_config(opts: &RunOptions) -> MasterConfig {
    target_rt::master_config(opts, opts.params.feedback_loss_cycles, &opts.params.safety)
}

/// [`master_config`] with the drives' mode and RPDOs following the controller's command kind,
/// as `target_rt::run` does.
fn kind_config(opts: &RunOptions, app: &RigApp) -> MasterConfig {
    let mut c = master_config(opts);
    target_rt::apply_command_kind(&mut c, app.command_kind()).expect("command kind");
    c
}

/// Whether axis `i` is safe in the plant's truth: holding brake engaged (physics), target
/// current 0, drive not in OPERATION ENABLED.
pub fn axis_safe(t: &SyncTruth, i: usize) -> bool {
    t.axes[i].brake_engaged
        && t.target_current_a[i] == 0.0
        && t.statusword[i] & OE_MASK.0 != OE_MASK.1
}

/// Every axis safe in `t`.
pub fn all_safe(t: &SyncTruth) -> bool {
    (0..t.axis_count).all(|i| axis_safe(t, i))
}

// The in-memory bus with the emulator on it, as the cycle driver sees it: borrowed from the
// pair's fields for one cycle (or one plant-side call).
macro_rules! link {
    ($p:expr) => {
        Link {
            emu: &mut $p.emu,
            q_plant: &mut $p.q_plant,
            q_master: &mut $p.q_master,
            held_plant: &mut $p.held_plant,
            held_master: &mut $p.held_master,
            filter_to_plant: &mut $p.filter_to_plant,
            filter_to_master: &mut $p.filter_to_master,
            bus: &mut $p.bus,
            step: $p.steps,
            period_s: $p.period_us as f64 * 1e-6,
            phase: $p.master.phase(),
            master_cycle: $p.master.cycle(),
            round: 0,
            tick_without_sync: false,
        }
    };
}

impl Pair {
    /// Two drives, the sensor, `RigParams::default()`, target-rt's default options in
    /// lockstep at 1 ms; a trace of `trace_capacity` snapshots allocated up front.
    pub fn new(trace_capacity: usize) -> Self {
        let url = "udp://239.74.163.2:43113".parse().expect("url");
        let mut opts = RunOptions::new(url);
        opts.mode = target_rt::runner::Mode::Lockstep;
        Self::with_options(opts, &RigParams::default(), trace_capacity)
    }

    /// A pair from target-rt's options and the plant's rig parameters.
    pub fn with_options(opts: RunOptions, rig: &RigParams, trace_capacity: usize) -> Self {
        let app = RigApp::new(opts.params.clone(), opts.axes, None).expect("app");
        let master = Master::new(kind_config(&opts, &app)).expect("master");
        let loop_cfg = target_rt::loop_config(&opts, &opts.params.safety);
        let emu = build_emulator(rig);
        let period_us = opts.period_us;
        let clock = MockClock::new(0);
        Self {
            driver: CycleDriver::new(&clock, FeedbackWait::UntilQuiet),
            clock,
            telemetry: CycleTelemetry::new(),
            master,
            app,
            emu,
            loop_cfg,
            opts,
            steps: 0,
            k: 0,
            now_us: 0,
            period_us,
            q_plant: VecDeque::with_capacity(BUS_CAPACITY),
            q_master: VecDeque::with_capacity(BUS_CAPACITY),
            held_plant: VecDeque::with_capacity(BUS_CAPACITY),
            held_master: VecDeque::with_capacity(BUS_CAPACITY),
            filter_to_plant: None,
            filter_to_master: None,
            bus: BusCounters::default(),
            stop_request: None,
            immediate: false,
            realtime_stall_budget: None,
            realtime_max_overruns: None,
            pending_late_us: None,
            overrun_next: 0,
            master_alive: true,
            plant_booted: false,
            unheard_log: VecDeque::with_capacity(64),
            finished: false,
            stopped_at_step: None,
            entered: PhaseCycles::default(),
            trace: Vec::with_capacity(trace_capacity),
        }
    }

    fn period_s(&self) -> f64 {
        self.period_us as f64 * 1e-6
    }

    /// A new target-rt process on the same plant (the plant keeps running, its brakes hold
    /// the arm where the last run left it): a fresh master and application from `opts`, the
    /// runner's state from zero, the bus emptied; the trace is kept.
    pub fn restart_target(&mut self, opts: RunOptions) {
        self.app = RigApp::new(opts.params.clone(), opts.axes, None).expect("app");
        self.master = Master::new(kind_config(&opts, &self.app)).expect("master");
        self.loop_cfg = target_rt::loop_config(&opts, &opts.params.safety);
        self.period_us = opts.period_us;
        self.opts = opts;
        self.k = 0;
        self.now_us = 0;
        // A new process: the driver's time starts again.
        self.driver = CycleDriver::new(&self.clock, FeedbackWait::UntilQuiet);
        self.q_plant.clear();
        self.q_master.clear();
        self.held_plant.clear();
        self.held_master.clear();
        self.stop_request = None;
        self.immediate = false;
        self.pending_late_us = None;
        self.overrun_next = 0;
        self.master_alive = true;
        self.finished = false;
        self.stopped_at_step = None;
        self.entered = PhaseCycles::default();
    }

    /// The snapshots so far (one per step, up to the capacity given at construction).
    pub fn trace(&self) -> &[Snapshot] {
        &self.trace
    }

    /// Whether the master is still being called.
    pub fn master_alive(&self) -> bool {
        self.master_alive && !self.finished
    }

    /// Puts a foreign frame on the bus (no filter): both the plant and the master receive it
    /// in the next cycle, as every node on a CAN bus does.
    pub fn inject(&mut self, f: CanFrame) {
        self.inject_to_plant(f);
        self.inject_to_master(f);
    }

    /// Puts a foreign frame on the bus towards the plant only (no filter), delivered in the next
    /// cycle before the master's frames.
    pub fn inject_to_plant(&mut self, f: CanFrame) {
        push_bounded(&mut self.q_plant, f, &mut self.bus.overflow);
    }

    /// Puts a foreign frame on the bus towards the master (no filter), delivered in the next
    /// cycle's drain before SYNC.
    pub fn inject_to_master(&mut self, f: CanFrame) {
        push_bounded(&mut self.q_master, f, &mut self.bus.overflow);
    }

    /// Sets the filter of the frames the master sends.
    pub fn on_to_plant(&mut self, f: impl FnMut(&FrameCtx, &CanFrame) -> Fate + 'static) {
        self.filter_to_plant = Some(Box::new(f));
    }

    /// Sets the filter of the frames the plant sends.
    pub fn on_to_master(&mut self, f: impl FnMut(&FrameCtx, &CanFrame) -> Fate + 'static) {
        self.filter_to_master = Some(Box::new(f));
    }

    /// Stops calling the master (SIGKILL): no last frame; every later step ticks the plant on
    /// its own clock.
    pub fn kill_master(&mut self) {
        self.master_alive = false;
    }

    /// Realtime mirror: the next `n` cycles each count as an overrun.
    pub fn overrun_next(&mut self, n: u32) {
        self.overrun_next = n;
    }

    fn send_out(&mut self, dir: Dir, out: &Outbox) {
        link!(self).send_out(dir, out);
    }

    /// One tick of the plant's own clock (`servo_tick(T)` then `poll`), as a realtime plant
    /// (or a lockstep plant after its master timeout) runs without SYNC. Its frames go to the
    /// master's queue while the master lives, into the void otherwise.
    pub fn plant_tick(&mut self) {
        let mut out = Outbox::default();
        let period_s = self.period_s();
        let prev = alloc::set_side(alloc::Side::Plant);
        self.emu.servo_tick(period_s, &mut out);
        let t = self.emu.time_s();
        self.emu.poll(t, &mut out);
        alloc::set_side(prev);
        if self.master_alive() {
            self.send_out(Dir::ToMaster, &out);
        } else {
            self.bus.unheard += out.len() as u64;
            for f in out.iter() {
                push_bounded(&mut self.unheard_log, *f, &mut self.bus.overflow);
            }
        }
    }

    /// The master sleeps for `n` periods while the plant runs on its own clock (one tick per
    /// period); frames the plant sends meanwhile wait for the master's next drain. With
    /// [`Pair::realtime_stall_budget`] set, the next cycle applies the runner's realtime
    /// stall check (`late = n * T`).
    pub fn stall_master(&mut self, n: u32) {
        for _ in 0..n {
            self.steps += 1;
            self.plant_tick();
            self.record();
        }
        self.pending_late_us = Some(u64::from(n) * self.period_us);
    }

    /// One master cycle with SYNC off while the plant ticks on its own clock.
    pub fn step_without_sync(&mut self) {
        self.cycle(false);
    }

    /// One lockstep cycle (see the module doc); a plant tick once the master is dead or the
    /// runner would have exited.
    pub fn step(&mut self) {
        self.cycle(true);
    }

    fn cycle(&mut self, sync: bool) {
        self.steps += 1;
        if !self.master_alive() {
            self.plant_tick();
            self.record();
            return;
        }
        let bringup = matches!(self.master.phase(), Phase::WaitBoot | Phase::Configure);
        // Realtime mirrors: the runner's wake check and overrun count, judged by the driver.
        if let (Some(late_us), Some(budget)) =
            (self.pending_late_us.take(), self.realtime_stall_budget)
        {
            self.driver
                .simulate_late_wake(Nanos(late_us * 1_000), budget);
        }
        if self.overrun_next > 0 {
            self.overrun_next -= 1;
            self.driver
                .simulate_overrun(self.realtime_max_overruns.unwrap_or(0));
        }
        if !self.plant_booted {
            // Power-on: the plant's boot-ups (through the filter) wait for the first drain.
            self.plant_booted = true;
            let mut o = Outbox::default();
            let p = alloc::set_side(alloc::Side::Plant);
            self.emu.boot(0, &mut o);
            alloc::set_side(p);
            self.send_out(Dir::ToMaster, &o);
        }
        // Frames held back last cycle arrive now, before this cycle's SYNC.
        while let Some(f) = self.held_master.pop_front() {
            push_bounded(&mut self.q_master, f, &mut self.bus.overflow);
        }
        while let Some(f) = self.held_plant.pop_front() {
            push_bounded(&mut self.q_plant, f, &mut self.bus.overflow);
        }
        let stop = Requested {
            reason: self.stop_request,
            immediate: self.immediate,
        };
        let mut link = link!(self);
        link.tick_without_sync = !sync && !bringup;
        // The harness runs lockstep whatever target-rt's options say (their realtime rules are
        // the mirrors above).
        let mode = std::mem::replace(
            &mut self.loop_cfg.timing.mode,
            target_rt::runner::Mode::Lockstep,
        );
        let prev = alloc::set_side(alloc::Side::Target);
        let end = self.driver.cycle(
            &mut CycleIo {
                bus: &mut link,
                clock: &self.clock,
                master: &mut self.master,
                app: &mut Noting {
                    app: &mut self.app,
                    entered: &mut self.entered,
                },
                stop: &stop,
                telemetry: &self.telemetry,
            },
            &self.loop_cfg,
            sync,
        );
        alloc::set_side(prev);
        self.loop_cfg.timing.mode = mode;
        if bringup {
            // The runner's 1 ms bring-up window, on the hand-driven clock.
            self.clock.advance(BRINGUP_STEP_US * 1_000);
        }
        self.now_us = self.driver.now().get();
        self.k = self.driver.k();
        self.note_phase();
        if self.master.phase() == Phase::Stopped && self.stopped_at_step.is_none() {
            self.stopped_at_step = Some(self.steps);
        }
        if end == CycleEnd::Done {
            self.finished = true;
        }
        self.record();
    }

    fn note_phase(&mut self) {
        note_phase(&self.master, &mut self.entered);
    }

    fn record(&mut self) {
        if self.trace.len() < self.trace.capacity() {
            let s = self.snapshot();
            self.trace.push(s);
        }
    }

    /// The state of both sides now.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            step: self.steps,
            master_alive: self.master_alive(),
            phase: self.master.phase(),
            master_cycle: self.master.cycle(),
            stop_reason: self.master.stop_reason(),
            sync_counter: self.master.sync_counter(),
            missed_feedback: self.master.missed_feedback(),
            late_feedback: self.master.late_feedback(),
            feedback: [self.master.axis_feedback(0), self.master.axis_feedback(1)],
            truth: *self.emu.last_truth(),
            plant_time_s: self.emu.time_s(),
        }
    }

    /// Steps until `done` holds (checked after each step) or `max` steps; returns the steps
    /// taken, `None` if `done` never held.
    pub fn run_until(&mut self, max: u64, mut done: impl FnMut(&Pair) -> bool) -> Option<u64> {
        for i in 1..=max {
            self.step();
            if done(self) {
                return Some(i);
            }
        }
        None
    }

    /// Steps until the run phase (panics after `max`).
    pub fn run_to_run_phase(&mut self, max: u64) -> u64 {
        self.run_until(max, |p| p.master.phase() == Phase::Run)
            .expect("run phase not reached")
    }

    /// Steps until the runner would have left its loop (panics after `max`).
    pub fn run_to_finish(&mut self, max: u64) -> u64 {
        self.run_until(max, |p| p.finished)
            .expect("the runner's loop did not end")
    }

    /// After the master is gone: plant ticks on its own clock until every axis is safe in the
    /// truth; returns the ticks taken (0: safe already), `None` after `max`.
    pub fn settle_plant(&mut self, max: u64) -> Option<u64> {
        assert!(!self.master_alive(), "the master still runs");
        if all_safe(self.emu.last_truth()) {
            return Some(0);
        }
        for i in 1..=max {
            self.step();
            if all_safe(self.emu.last_truth()) {
                return Some(i);
            }
        }
        None
    }
}

// The master cycle at which each phase was first seen.
fn note_phase(master: &Master, e: &mut PhaseCycles) {
    let c = master.cycle();
    let slot = match master.phase() {
        Phase::WaitBoot => return,
        Phase::Configure => &mut e.configure,
        Phase::Enable => &mut e.enable,
        Phase::Run => &mut e.run,
        Phase::Stopped => &mut e.stopped,
    };
    slot.get_or_insert(c);
}

// The application, noting the phase right after its step (before the runner's end
// conditions may stop the master in the same cycle).
struct Noting<'a> {
    app: &'a mut RigApp,
    entered: &'a mut PhaseCycles,
}

impl CycleApp for Noting<'_> {
    fn cycle_timing(&mut self, deadline_ns: u64, wake_latency_ns: u64) {
        self.app.cycle_timing(deadline_ns, wake_latency_ns);
    }
    fn step(&mut self, cycle: u64, t_s: f64, master: &mut Master) {
        self.app.step(cycle, t_s, master);
        note_phase(master, self.entered);
    }
}

// [`Pair::stop_request`] and [`Pair::immediate`] as the runner's stop flag.
struct Requested {
    reason: Option<StopReason>,
    immediate: bool,
}

impl StopFlag for Requested {
    fn stop_requested(&self) -> bool {
        self.reason.is_some()
    }
    fn immediate(&self) -> bool {
        self.immediate && self.reason.is_some()
    }
    fn reason(&self) -> StopReason {
        self.reason.unwrap_or(StopReason::Requested)
    }
}

struct Link<'a> {
    emu: &'a mut Emulator,
    q_plant: &'a mut VecDeque<CanFrame>,
    q_master: &'a mut VecDeque<CanFrame>,
    held_plant: &'a mut VecDeque<CanFrame>,
    held_master: &'a mut VecDeque<CanFrame>,
    filter_to_plant: &'a mut Option<Filter>,
    filter_to_master: &'a mut Option<Filter>,
    bus: &'a mut BusCounters,
    step: u64,
    period_s: f64,
    phase: Phase,
    master_cycle: u64,
    /// Plant pumps of this cycle's exchange.
    round: usize,
    /// A cycle without SYNC outside bring-up: the plant's own clock moves it (first round).
    tick_without_sync: bool,
}

impl Link<'_> {
    // A frame enters the bus in `dir`: the filter decides its fate.
    fn send(&mut self, dir: Dir, f: CanFrame) {
        let ctx = FrameCtx {
            step: self.step,
            master_cycle: self.master_cycle,
            phase: self.phase,
            dir,
        };
        let prev = alloc::set_side(alloc::Side::Harness);
        let filter = match dir {
            Dir::ToPlant => self.filter_to_plant.as_mut(),
            Dir::ToMaster => self.filter_to_master.as_mut(),
        };
        let fate = filter.map_or(Fate::Pass, |g| g(&ctx, &f));
        alloc::set_side(prev);
        let (q, held) = match dir {
            Dir::ToPlant => (&mut *self.q_plant, &mut *self.held_plant),
            Dir::ToMaster => (&mut *self.q_master, &mut *self.held_master),
        };
        let c = &mut *self.bus;
        match fate {
            Fate::Pass => push_bounded(q, f, &mut c.overflow),
            Fate::Drop => c.dropped += 1,
            Fate::Duplicate => {
                c.duplicated += 1;
                push_bounded(q, f, &mut c.overflow);
                push_bounded(q, f, &mut c.overflow);
            }
            Fate::Replace(g) => {
                c.replaced += 1;
                push_bounded(q, g, &mut c.overflow);
            }
            Fate::Hold => {
                c.held += 1;
                push_bounded(held, f, &mut c.overflow);
            }
        }
    }

    fn send_out(&mut self, dir: Dir, out: &Outbox) {
        for f in out.iter() {
            self.send(dir, *f);
        }
    }

    // Everything waiting for the plant goes in, in order; its answers go on the bus.
    fn pump_plant(&mut self) {
        let mut out = Outbox::default();
        while let Some(f) = self.q_plant.pop_front() {
            self.bus.to_plant += 1;
            out.clear();
            let prev = alloc::set_side(alloc::Side::Plant);
            let t = self.emu.time_s();
            self.emu.on_frame(&f, t, Some(self.period_s), &mut out);
            alloc::set_side(prev);
            self.send_out(Dir::ToMaster, &out);
        }
    }

    fn poll_plant(&mut self) {
        let mut out = Outbox::default();
        let prev = alloc::set_side(alloc::Side::Plant);
        let t = self.emu.time_s();
        self.emu.poll(t, &mut out);
        alloc::set_side(prev);
        self.send_out(Dir::ToMaster, &out);
    }

    fn take_for_master(&mut self) -> Option<CanFrame> {
        let f = self.q_master.pop_front()?;
        self.bus.to_master += 1;
        Some(f)
    }
}

// The exchange of a fast plant inside the feedback window: the plant takes everything sent
// to it, then the master everything sent back, ... until the bus is quiet (or stuck after
// [`MAX_ROUNDS`]).
impl CycleBus for Link<'_> {
    fn poll(&mut self) -> Received {
        self.take_for_master()
            .map_or(Received::Nothing, Received::Frame)
    }

    fn recv_timeout(&mut self, _timeout: Nanos) -> Received {
        if let Some(f) = self.take_for_master() {
            return Received::Frame(f);
        }
        if self.round > 0 && self.q_plant.is_empty() {
            return Received::Ended;
        }
        if self.round >= MAX_ROUNDS {
            self.bus.stuck += 1;
            return Received::Ended;
        }
        let prev = alloc::set_side(alloc::Side::Harness);
        self.pump_plant();
        if self.round == 0 {
            if self.tick_without_sync {
                // No SYNC: the plant's own clock moves it.
                let mut o = Outbox::default();
                let p = alloc::set_side(alloc::Side::Plant);
                self.emu.servo_tick(self.period_s, &mut o);
                alloc::set_side(p);
                self.send_out(Dir::ToMaster, &o);
            }
            self.poll_plant();
        }
        alloc::set_side(prev);
        self.round += 1;
        self.take_for_master()
            .map_or(Received::Ended, Received::Frame)
    }

    fn send(&mut self, out: &Outbox) -> u64 {
        let prev = alloc::set_side(alloc::Side::Harness);
        self.send_out(Dir::ToPlant, out);
        alloc::set_side(prev);
        0
    }

    fn observe(&mut self, master: &Master) {
        self.phase = master.phase();
        self.master_cycle = master.cycle();
    }
}

fn push_bounded(q: &mut VecDeque<CanFrame>, f: CanFrame, overflow: &mut u64) {
    if q.len() < q.capacity() {
        q.push_back(f);
    } else {
        *overflow += 1;
    }
}

// ---------------------------------------------------------------------------------------------
// Frame helpers
// ---------------------------------------------------------------------------------------------

/// An SDO server response (0x580 + node) for `index:sub`.
fn is_sdo_reply(f: &CanFrame, node: u8, index: u16) -> bool {
    f.id() == 0x580 + u32::from(node)
        && f.len() == 8
        && u16::from_le_bytes([f.data()[1], f.data()[2]]) == index
}

/// An expedited upload response is `f` (0x4n command specifier).
fn is_upload_reply(f: &CanFrame) -> bool {
    f.len() == 8 && f.data()[0] & 0xE0 == 0x40
}

/// `f` with its expedited value replaced by `value`.
fn with_value(f: &CanFrame, value: u32) -> CanFrame {
    let mut d = [0u8; 8];
    d.copy_from_slice(f.data());
    d[4..8].copy_from_slice(&value.to_le_bytes());
    CanFrame::new(f.id() as u16, &d).expect("frame")
}

/// An SDO abort from the server of `f` for its index and sub.
fn abort_of(f: &CanFrame, code: u32) -> CanFrame {
    let mut d = [0u8; 8];
    d[0] = 0x80;
    d[1..4].copy_from_slice(&f.data()[1..4]);
    d[4..8].copy_from_slice(&code.to_le_bytes());
    CanFrame::new(f.id() as u16, &d).expect("frame")
}

fn is_heartbeat(f: &CanFrame, node: u8) -> bool {
    f.id() == 0x700 + u32::from(node)
}

// ---------------------------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------------------------

/// How a stop case ended.
#[derive(Debug)]
struct StopOutcome {
    reason: StopReason,
    stop_cycle: u64,
    stopped_at_step: u64,
    finished_at_step: u64,
    /// Plant ticks after target-rt exited until every axis was safe (0: safe at exit).
    settle_ticks: u64,
    reached_run: bool,
    entered: PhaseCycles,
}

impl StopOutcome {
    /// Stop cycle counted from the run phase's entry.
    fn after_run(&self) -> u64 {
        self.stop_cycle - self.entered.run.expect("run phase reached")
    }
    /// Stop cycle counted from NMT start (the enable phase's entry).
    fn after_enable(&self) -> u64 {
        self.stop_cycle - self.entered.enable.expect("enable phase reached")
    }
}

/// Runs `pair` until the runner's loop ends, then the plant alone until every axis is safe;
/// asserts the stop reason and that every axis is safe in the end.
fn finish_and_settle(mut pair: Pair, max_steps: u64) -> (StopOutcome, Pair) {
    let finished_after = pair.run_to_finish(max_steps);
    let finished_at_step = pair.steps;
    let _ = finished_after;
    let settle_ticks = pair
        .settle_plant(200)
        .expect("every axis safe within 200 ticks");
    let t = pair.emu.last_truth();
    for i in 0..t.axis_count {
        assert!(axis_safe(t, i), "axis {i} not safe: {t:?}");
    }
    let o = StopOutcome {
        reason: pair.master.stop_reason().expect("a stop reason"),
        stop_cycle: pair.master.stop_cycle().expect("a stop cycle"),
        stopped_at_step: pair.stopped_at_step.expect("stopped"),
        finished_at_step,
        settle_ticks,
        reached_run: pair.master.reached_run(),
        entered: pair.entered,
    };
    eprintln!("{o:?}");
    assert!(o.stopped_at_step <= o.finished_at_step);
    (o, pair)
}

/// Cycles bring-up takes in the harness (asserted by the first test).
fn run_phase_pair() -> (Pair, u64) {
    let mut p = Pair::new(16_384);
    let n = p.run_to_run_phase(10_000);
    (p, n)
}

/// A node that boots twice during bring-up (its late power-on boot-up, then the NMT reset's,
/// as when both processes start at once) gets its configuration redone, not a stop; a boot-up
/// in the run phase still stops (the node lost its configuration under the master).
#[test]
fn a_second_boot_up_during_configuration_restarts_it() {
    let mut p = Pair::new(0);
    let mut injected = 0;
    for _ in 0..40 {
        if p.master.phase() == Phase::Configure && injected < 2 {
            p.inject_to_master(CanFrame::new(0x701, &[0x00]).expect("frame"));
            injected += 1;
        }
        p.step();
    }
    assert_eq!(injected, 2, "configuration never seen");
    let n = p.run_to_run_phase(10_000);
    assert_eq!(
        p.master.phase(),
        Phase::Run,
        "after {n} steps: {:?}",
        p.master.stop_reason()
    );
    assert!(p.master.stop_reason().is_none());
}

#[test]
fn bring_up_then_2000_run_cycles_allocate_nothing() {
    let (mut p, bringup) = run_phase_pair();
    eprintln!(
        "run phase after {bringup} steps (master cycle {}, k {})",
        p.master.cycle(),
        p.k
    );
    assert_eq!(p.master.phase(), Phase::Run);
    // Let the brakes release and the controller settle in before counting.
    for _ in 0..100 {
        p.step();
    }
    alloc::arm();
    for _ in 0..2000 {
        p.step();
    }
    let counts = alloc::disarm();
    eprintln!("allocations over 2000 run cycles: {counts:?}");
    assert_eq!(p.master.phase(), Phase::Run, "{:?}", p.master.stop_reason());
    assert_eq!(counts.of(alloc::Side::Target), 0, "target side: {counts:?}");
    assert_eq!(counts.of(alloc::Side::Plant), 0, "plant side: {counts:?}");
    assert_eq!(counts.of(alloc::Side::Harness), 0, "harness: {counts:?}");
    assert_eq!(p.master.missed_feedback(), 0);
    assert_eq!(p.master.late_feedback(), 0);
    assert_eq!(p.bus.stuck, 0);
    assert_eq!(p.bus.overflow, 0);
    assert!(p.master.limit_checks() >= 20, "{}", p.master.limit_checks());
    // Every axis enabled and powered at the end (the run is real).
    let t = p.emu.last_truth();
    for i in 0..2 {
        assert_eq!(t.statusword[i] & OE_MASK.0, OE_MASK.1);
        assert!(!t.axes[i].brake_engaged);
    }
}

/// Position and velocity commands (CSP / CSV, the built-in `csp` and `csv`): the cycle path
/// of target-rt (application, controller, master with RPDO2) allocates nothing either.
#[test]
fn csp_and_csv_run_cycles_allocate_nothing() {
    for choice in [
        target_rt::controller::ControllerChoice::Csp,
        target_rt::controller::ControllerChoice::Csv,
    ] {
        let url = "udp://239.74.163.2:43113".parse().expect("url");
        let mut opts = RunOptions::new(url);
        opts.mode = target_rt::runner::Mode::Lockstep;
        opts.params.controller = choice;
        let mut p = Pair::with_options(opts, &RigParams::default(), 16_384);
        p.run_to_run_phase(10_000);
        assert_eq!(p.master.phase(), Phase::Run, "{choice:?}");
        for _ in 0..100 {
            p.step();
        }
        alloc::arm();
        for _ in 0..2000 {
            p.step();
        }
        let counts = alloc::disarm();
        assert_eq!(
            p.master.phase(),
            Phase::Run,
            "{choice:?}: {:?}",
            p.master.stop_reason()
        );
        assert_eq!(
            counts.of(alloc::Side::Target),
            0,
            "{choice:?} target side: {counts:?}"
        );
        assert_eq!(
            counts.of(alloc::Side::Plant),
            0,
            "{choice:?} plant side: {counts:?}"
        );
        assert_eq!(p.master.missed_feedback(), 0);
        let t = p.emu.last_truth();
        for i in 0..2 {
            assert_eq!(t.statusword[i] & OE_MASK.0, OE_MASK.1, "{choice:?}");
            assert!(!t.axes[i].brake_engaged, "{choice:?}");
        }
    }
}

#[test]
fn counting_allocator_counts_per_side() {
    alloc::arm();
    let prev = alloc::set_side(alloc::Side::Target);
    let b = std::hint::black_box(Box::new(7u64));
    drop(b);
    alloc::set_side(prev);
    let c = alloc::disarm();
    assert_eq!(c.allocs, [0, 1, 0]);
    assert_eq!(c.frees, [0, 1, 0]);
}

/// A pair in the run phase, `extra` cycles in (brakes released, controller tracking).
fn running(extra: u64) -> Pair {
    let (mut p, _) = run_phase_pair();
    for _ in 0..extra {
        p.step();
    }
    assert_eq!(p.master.phase(), Phase::Run);
    p
}

/// Where a stop cycle is counted from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum At {
    /// `Master::stop_cycle` itself (bring-up: counts 1 ms bring-up steps).
    Abs(u64),
    /// Cycles after NMT start (the enable phase's entry).
    Enable(u64),
    /// Cycles after the run phase's entry.
    Run(u64),
}

/// Asserts the outcome's reason, exact stop cycle and the plant ticks after target-rt's exit
/// until every axis was safe (0: safe when target-rt exited).
fn expect_stop(o: &StopOutcome, reason: StopReason, at: At, settle_ticks: u64) {
    let got = match at {
        At::Abs(_) => At::Abs(o.stop_cycle),
        At::Enable(_) => At::Enable(o.after_enable()),
        At::Run(_) => At::Run(o.after_run()),
    };
    assert_eq!(
        (o.reason, got, o.settle_ticks),
        (reason, at, settle_ticks),
        "{o:?}"
    );
}

const STOP_MAX_STEPS: u64 = 10_000;
/// NodeCore's EMCY for a SYNC timeout (CiA 301 0x8100, communication).
const EMCY_SYNC_LOST: u16 = 0x8100;
/// The boot timeout (3 s) on the 1 ms bring-up clock.
const BOOT_TIMEOUT_CYCLE: u64 = 3_001;

#[test]
fn stop_boot_timeout() {
    let mut p = Pair::new(0);
    p.on_to_master(|_, f| {
        if is_heartbeat(f, 2) {
            Fate::Drop
        } else {
            Fate::Pass
        }
    });
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(
        &o,
        StopReason::BootTimeout { missing_node: 2 },
        At::Abs(BOOT_TIMEOUT_CYCLE),
        0,
    );
    assert!(!o.reached_run);
}

#[test]
fn stop_sdo_failed_by_abort() {
    let mut p = Pair::new(0);
    let mut first = true;
    p.on_to_master(move |_, f| {
        if first && f.id() == 0x581 {
            first = false;
            Fate::Replace(abort_of(f, 0x0602_0000))
        } else {
            Fate::Pass
        }
    });
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(
        &o,
        StopReason::SdoFailed {
            node: 1,
            index: 0x1000,
            sub: 0,
            abort_code: 0x0602_0000,
        },
        // Every node is configured through before the stop (each failing node is named), so
        // the stop comes when the last node has finished its configuration.
        At::Abs(71),
        0,
    );
}

#[test]
fn stop_sdo_failed_by_timeout() {
    let mut p = Pair::new(0);
    p.on_to_master(|_, f| {
        if f.id() == 0x582 {
            Fate::Drop
        } else {
            Fate::Pass
        }
    });
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(
        &o,
        StopReason::SdoFailed {
            node: 2,
            index: 0x1000,
            sub: 0,
            abort_code: 0x0504_0000,
        },
        // The request went out at step 2; its 1 s timeout is found at the start of cycle 1003
        // and the configuration stops in that same cycle.
        At::Abs(1003),
        0,
    );
}

#[test]
fn stop_wrong_device_type() {
    let mut p = Pair::new(0);
    p.on_to_master(|_, f| {
        if is_sdo_reply(f, 2, 0x1000) && is_upload_reply(f) {
            Fate::Replace(with_value(f, 0x0002_0191))
        } else {
            Fate::Pass
        }
    });
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(
        &o,
        StopReason::WrongDeviceType {
            node: 2,
            device_type: 0x0002_0191,
        },
        At::Abs(71),
        0,
    );
}

#[test]
fn stop_verify_mismatch() {
    let mut p = Pair::new(0);
    p.on_to_master(|ctx, f| {
        if ctx.phase == Phase::Configure && is_sdo_reply(f, 1, 0x6072) && is_upload_reply(f) {
            Fate::Replace(with_value(f, 1000))
        } else {
            Fate::Pass
        }
    });
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(
        &o,
        StopReason::VerifyMismatch {
            node: 1,
            index: 0x6072,
            sub: 0,
            written: 19_200,
            read: 1000,
        },
        At::Abs(71),
        0,
    );
}

#[test]
fn stop_enable_timeout() {
    let mut p = Pair::new(0);
    p.on_to_plant(|_, f| {
        if f.id() == 0x202 {
            Fate::Drop
        } else {
            Fate::Pass
        }
    });
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(
        &o,
        StopReason::EnableTimeout {
            node: 2,
            statusword: Some(0x0240),
            emcy_code: None,
        },
        At::Enable(2001),
        0,
    );
    assert!(!o.reached_run);
}

/// Node 2 keeps reporting FAULT (its TPDO1 statusword is replaced in flight, after an EMCY
/// 0x2310 of its own): the enable sequence tries a bounded number of fault resets (3), then
/// stops naming the node, the count and the EMCY instead of resetting until the timeout.
#[test]
fn stop_fault_persists_after_bounded_resets() {
    let mut p = Pair::new(0);
    p.on_to_master(move |_, f| {
        if f.id() == 0x182 && f.len() == 8 {
            let mut d = [0u8; 8];
            d.copy_from_slice(f.data());
            d[0] = 0x08; // statusword: FAULT
            d[1] = 0x02;
            Fate::Replace(CanFrame::new(0x182, &d).expect("frame"))
        } else {
            Fate::Pass
        }
    });
    p.inject_to_master(CanFrame::new(0x082, &[0x10, 0x23, 0x03, 0, 0, 0, 0, 0]).expect("frame"));
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    assert!(!o.reached_run);
    let StopReason::FaultPersists {
        node,
        resets,
        emcy_code,
    } = o.reason
    else {
        panic!("{o:?}");
    };
    assert_eq!((node, resets), (2, 3), "{o:?}");
    assert_eq!(emcy_code, 0x2310, "last EMCY {emcy_code:#06x}");
    // Well before the 2 s enable timeout: three reset edges take a few cycles each.
    assert!(o.after_enable() < 100, "{o:?}");
    let msg = o.reason.to_string();
    assert!(
        msg.contains("node 2") && msg.contains("3 fault resets"),
        "{msg}"
    );
}

#[test]
fn stop_feedback_lost() {
    let mut p = running(100);
    p.on_to_master(|_, f| {
        if f.id() == 0x181 {
            Fate::Drop
        } else {
            Fate::Pass
        }
    });
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(&o, StopReason::FeedbackLost { node: 1 }, At::Run(109), 0);
}

/// Node 1's heartbeats stop. In lockstep target-rt checks the plant's heartbeat rate on its
/// own time base and names the silence a time-base mismatch (plant 0 = none within the
/// consumer timeout) in the same cycle the heartbeat consumer would have fired.
#[test]
fn stop_heartbeat_lost_in_lockstep_is_named_a_time_base_mismatch() {
    let mut p = running(100);
    p.on_to_master(|_, f| {
        if is_heartbeat(f, 1) {
            Fate::Drop
        } else {
            Fate::Pass
        }
    });
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(
        &o,
        StopReason::ConfigMismatch {
            node: 1,
            what: ConfigItem::HeartbeatTimeBase,
            plant: 0,
            target: 100_000,
        },
        At::Run(393),
        0,
    );
}

/// Without target-rt's lockstep timing check (its options say realtime; the harness still
/// runs lockstep) the same silence is `HeartbeatLost`.
#[test]
fn stop_heartbeat_lost() {
    let url = "udp://239.74.163.2:43113".parse().expect("url");
    let opts = RunOptions::new(url);
    let mut p = Pair::with_options(opts, &RigParams::default(), 0);
    p.run_to_run_phase(10_000);
    for _ in 0..100 {
        p.step();
    }
    p.on_to_master(|_, f| {
        if is_heartbeat(f, 1) {
            Fate::Drop
        } else {
            Fate::Pass
        }
    });
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(&o, StopReason::HeartbeatLost { node: 1 }, At::Run(393), 0);
}

#[test]
fn stop_drive_fault_from_a_corrupted_rpdo() {
    let mut p = running(100);
    let mut first = true;
    p.on_to_plant(move |_, f| {
        if first && f.id() == 0x201 {
            first = false;
            Fate::Replace(CanFrame::new(0x201, &f.data()[..3]).expect("frame"))
        } else {
            Fate::Pass
        }
    });
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(
        &o,
        StopReason::DriveFault {
            node: 1,
            emcy_code: 0x8210,
        },
        At::Run(100),
        0,
    );
}

/// A foreign NMT stop for node 2 (another master on the bus): the drive quick-stops per
/// 0x6007 and falls silent (no PDO, no EMCY in NMT STOPPED), so target-rt sees it as lost
/// feedback after `feedback_loss_cycles`.
#[test]
fn stop_feedback_lost_after_a_foreign_nmt_stop() {
    let mut p = running(100);
    p.inject_to_plant(CanFrame::new(0x000, &[0x02, 2]).expect("frame"));
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(&o, StopReason::FeedbackLost { node: 2 }, At::Run(109), 0);
}

#[test]
fn stop_requested_by_the_run_bound() {
    let url = "udp://239.74.163.2:43113".parse().expect("url");
    let mut opts = RunOptions::new(url);
    opts.mode = target_rt::runner::Mode::Lockstep;
    opts.max_cycles = Some(500);
    let p = Pair::with_options(opts, &RigParams::default(), 0);
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(&o, StopReason::Requested, At::Enable(500), 0);
}

#[test]
fn stop_by_signal() {
    let mut p = running(100);
    p.stop_request = Some(StopReason::Signal { signal: 15 });
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(&o, StopReason::Signal { signal: 15 }, At::Run(101), 0);
}

#[test]
fn stop_limit_changed() {
    let mut p = running(0);
    p.on_to_master(|ctx, f| {
        if ctx.phase == Phase::Run && is_sdo_reply(f, 2, 0x6073) && is_upload_reply(f) {
            Fate::Replace(with_value(f, 5000))
        } else {
            Fate::Pass
        }
    });
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(
        &o,
        StopReason::LimitChanged {
            node: 2,
            index: 0x6073,
            expected: 6000,
            read: 5000,
        },
        At::Run(393),
        0,
    );
}

#[test]
fn stop_cycle_stall_realtime_mirror() {
    let mut p = running(100);
    p.realtime_stall_budget = Some(p.loop_cfg.stall_budget_periods);
    p.stall_master(p.loop_cfg.stall_budget_periods + 1);
    let (o, p) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(
        &o,
        StopReason::CycleStall {
            late_us: 11_000,
            budget_us: 10_000,
        },
        At::Run(100),
        0,
    );
    // Caught by target-rt first: no drive's supervision fired.
    for d in p.emu.drives() {
        assert_eq!(d.status().last_emcy, 0, "{:?}", d.status());
    }
}

#[test]
fn stop_overruns_realtime_mirror() {
    let mut p = running(100);
    p.realtime_max_overruns = Some(p.loop_cfg.max_consecutive_overruns);
    p.overrun_next(p.loop_cfg.max_consecutive_overruns);
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(&o, StopReason::Overruns { count: 20 }, At::Run(120), 0);
}

/// A stall beyond the drives' own SYNC timeout and RPDO deadline: the drives quick-stop on
/// their own (EMCY 0x8130 SYNC lost), and target-rt, waking, stops with `CycleStall` before
/// it reads their feedback.
#[test]
fn stall_beyond_the_drives_supervision_trips_both() {
    let mut p = running(100);
    p.realtime_stall_budget = Some(p.loop_cfg.stall_budget_periods);
    p.stall_master(20);
    let stall_end = p.steps;
    let (o, p) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(
        &o,
        StopReason::CycleStall {
            late_us: 20_000,
            budget_us: 10_000,
        },
        At::Run(100),
        0,
    );
    // The drives' SYNC-lost EMCY (0x8100) reached target-rt after its wake (the drives cleared it
    // with EMCY 0x0000 when SYNC came back).
    for d in p.master.drive_status() {
        assert!(
            d.emcy.iter().any(|e| e.code == EMCY_SYNC_LOST),
            "node {}: {:?}",
            d.node,
            d.emcy
        );
    }
    // And the drives had left OPERATION ENABLED during the stall.
    let end_of_stall = &p.trace()[..]
        .iter()
        .rfind(|s| s.step == stall_end)
        .expect("snapshot of the stall's last tick")
        .truth;
    for i in 0..2 {
        assert_ne!(end_of_stall.statusword[i] & OE_MASK.0, OE_MASK.1);
    }
}

/// One scenario with impairments (dropped and late TPDOs of node 2) and a SIGTERM stop.
fn impaired_run(drop_every: u64) -> Vec<String> {
    let mut p = Pair::new(4_000);
    let mut n = 0u64;
    p.on_to_master(move |ctx, f| {
        if ctx.phase == Phase::Run && f.id() == 0x182 {
            n += 1;
            if n.is_multiple_of(drop_every) {
                return Fate::Drop;
            }
            if n.is_multiple_of(131) {
                return Fate::Hold;
            }
        }
        Fate::Pass
    });
    p.run_until(2_000, |p| p.k >= 1_000).expect("1000 cycles");
    p.stop_request = Some(StopReason::Signal { signal: 15 });
    p.run_to_finish(STOP_MAX_STEPS);
    p.settle_plant(200).expect("safe");
    assert!(p.master.missed_feedback() > 0 && p.master.late_feedback() > 0);
    p.trace().iter().map(|s| format!("{s:?}")).collect()
}

#[test]
fn same_inputs_same_truth_and_master_states() {
    let a = impaired_run(97);
    let b = impaired_run(97);
    assert!(a.len() > 1_000, "{}", a.len());
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        assert_eq!(x, y, "step {}", i + 1);
    }
    // The comparison sees a change of input.
    assert_ne!(a, impaired_run(89));
}

/// target-rt killed mid-run (no last frame): the drives' own supervision, as target-rt
/// configured it at bring-up (read back from the plant's object dictionaries), takes every
/// axis out of OPERATION ENABLED within the shortest configured time plus one tick of the
/// plant's clock, then to the safe state (quick stop ramp, rest, brake engage delay), and the
/// arm stays put.
#[test]
fn killed_master_every_axis_safe_by_the_drives_supervision() {
    let mut p = running(300);
    let period_us = p.period_us;
    let od = &p.emu.drives()[0].core.od;
    let sync_timeout_us = u64::from(od.get_u32(0x2120, 0).expect("0x2120"));
    let rpdo_deadline_us = u64::from(od.get_u16(0x1400, 5).expect("0x1400:5")) * 1000;
    let consumer = od.get_u32(0x1016, 1).expect("0x1016:1");
    assert_eq!(consumer >> 16, 0x7F, "consumes the master's heartbeat");
    let consumer_us = u64::from(consumer & 0xFFFF) * 1000;
    eprintln!("configured: SYNC timeout {sync_timeout_us} us, RPDO deadline {rpdo_deadline_us} us, consumer {consumer_us} us");
    assert_eq!(
        (sync_timeout_us, rpdo_deadline_us, consumer_us),
        (12_000, 12_000, 60_000)
    );
    let budget_ticks = sync_timeout_us.min(rpdo_deadline_us).min(consumer_us) / period_us;
    let at_kill = *p.emu.last_truth();
    for i in 0..2 {
        assert_eq!(at_kill.statusword[i] & OE_MASK.0, OE_MASK.1);
        assert!(!at_kill.axes[i].brake_engaged);
    }
    p.kill_master();
    let mut left_oe = [None; 2];
    let mut safe = [None; 2];
    let mut excursion = [0.0f64; 2];
    for tick in 1..=200u64 {
        p.step();
        let t = *p.emu.last_truth();
        for i in 0..2 {
            excursion[i] = excursion[i].max((t.axes[i].theta - at_kill.axes[i].theta).abs());
            if left_oe[i].is_none() && t.statusword[i] & OE_MASK.0 != OE_MASK.1 {
                left_oe[i] = Some(tick);
            }
            match safe[i] {
                None if axis_safe(&t, i) => safe[i] = Some(tick),
                Some(_) => assert!(axis_safe(&t, i), "axis {i} unsafe again at {tick}"),
                None => {}
            }
        }
    }
    // The EMCYs the drives sent into the void, in order: (node, code).
    let emcy: Vec<(u32, u16)> = p
        .unheard_log
        .iter()
        .filter(|f| f.id() > 0x80 && f.id() < 0x100 && f.len() == 8)
        .map(|f| {
            (
                f.id() - 0x80,
                u16::from_le_bytes([f.data()[0], f.data()[1]]),
            )
        })
        .collect();
    eprintln!(
        "killed: left OE at ticks {left_oe:?}, safe at ticks {safe:?} (budget {budget_ticks} + 1), excursion {excursion:?} rad, EMCY {emcy:x?}, unheard frames {}",
        p.bus.unheard
    );
    for i in 0..2 {
        let left = left_oe[i].expect("left OPERATION ENABLED");
        assert!(left <= budget_ticks + 1, "axis {i}: {left} ticks");
        assert!(safe[i].is_some(), "axis {i} never safe");
        assert!(excursion[i] < 0.005, "axis {i}: {} rad", excursion[i]);
    }
    // Exact (deterministic): detected at tick 12 (13 ms after the drives' last SYNC stamp >
    // 12 ms) by the supervision the servo tick runs first, so visible in that tick's truth;
    // safe after the quick stop ramp, the rest detection and the brake engage delay (0x2110,
    // 20 ms); the arm is at rest at the kill (300 cycles in: the bumpless start's dwell holds
    // it where it was), so the ramp ends at once.
    assert_eq!(left_oe, [Some(budget_ticks); 2]);
    assert_eq!(safe, [Some(17); 2]);
    // SYNC timeout and RPDO deadline in the same poll, later the heartbeat consumer (60 ms).
    // SYNC timeout first (the RPDO deadline expires in the same poll; no second EMCY while
    // the communication error stands), later the heartbeat consumer (60 ms).
    assert_eq!(
        emcy,
        vec![(1, 0x8100), (2, 0x8100), (1, 0x8130), (2, 0x8130)]
    );
}

/// Sets up one case on a pair in the run phase.
type Setup = fn(&mut Pair);

/// target-rt's intruder and configuration checks, each reached in the harness: a foreign
/// frame on the bus (both sides receive it) or a frame changed in flight.
#[test]
fn stop_intruders_and_config_checks() {
    fn frame(id: u16, d: &[u8]) -> CanFrame {
        CanFrame::new(id, d).expect("frame")
    }
    let cases: Vec<(&str, Setup, StopReason, At)> = vec![
        (
            "foreign RPDO to node 1",
            |p| p.inject(frame(0x201, &[0x0F, 0, 0, 0, 10])),
            StopReason::ForeignRpdo {
                node: 1,
                cob_id: 0x201,
            },
            At::Run(100),
        ),
        (
            "second SYNC producer",
            |p| p.inject(frame(0x080, &[1])),
            StopReason::ForeignSync { cob_id: 0x080 },
            At::Run(100),
        ),
        (
            "foreign NMT stop of node 2",
            |p| p.inject(frame(0x000, &[0x02, 2])),
            StopReason::ForeignNmt {
                command: 0x02,
                node: 2,
            },
            At::Run(100),
        ),
        (
            "foreign SDO request to node 1",
            |p| p.inject(frame(0x601, &[0x40, 0x00, 0x10, 0, 0, 0, 0, 0])),
            StopReason::ForeignSdo {
                node: 1,
                cob_id: 0x601,
            },
            At::Run(100),
        ),
        (
            "second master heartbeat",
            |p| p.inject(frame(0x77F, &[0x05])),
            StopReason::ForeignMasterHeartbeat { cob_id: 0x77F },
            At::Run(100),
        ),
        (
            "a second device answering every SYNC as node 2",
            |p| {
                p.on_to_master(|_, f| {
                    if f.id() == 0x182 {
                        Fate::Duplicate
                    } else {
                        Fate::Pass
                    }
                })
            },
            StopReason::DuplicateTpdo {
                node: 2,
                cob_id: 0x182,
            },
            // The first duplicate uses up the one TPDO credit in hand; the second is caught.
            At::Run(101),
        ),
        (
            "duplicate SDO response of node 1",
            |p| {
                p.on_to_master(|_, f| {
                    if f.id() == 0x581 {
                        Fate::Duplicate
                    } else {
                        Fate::Pass
                    }
                })
            },
            StopReason::DuplicateSdoResponse {
                node: 1,
                cob_id: 0x581,
            },
            // At the first limit re-read SDO after the run phase's entry.
            At::Run(193),
        ),
        (
            "boot-up of node 1 while running",
            |p| p.inject_to_master(frame(0x701, &[0x00])),
            StopReason::NodeReset {
                node: 1,
                phase: Phase::Run,
            },
            At::Run(100),
        ),
        (
            "node 2 heartbeat pre-operational",
            |p| {
                p.on_to_master(|_, f| {
                    if is_heartbeat(f, 2) {
                        Fate::Replace(frame(0x702, &[0x7F]))
                    } else {
                        Fate::Pass
                    }
                })
            },
            StopReason::NodeStateChanged {
                node: 2,
                state: 0x7F,
            },
            // At node 2's next heartbeat (100 ms period).
            At::Run(192),
        ),
    ];
    let mut failures = Vec::new();
    for (name, setup, reason, at) in cases {
        let mut p = running(100);
        setup(&mut p);
        let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
        let got = match at {
            At::Abs(_) => At::Abs(o.stop_cycle),
            At::Enable(_) => At::Enable(o.after_enable()),
            At::Run(_) => At::Run(o.after_run()),
        };
        eprintln!(
            "{name}: {:?} at {got:?}, safe {} ticks after exit",
            o.reason, o.settle_ticks
        );
        if (o.reason, got) != (reason, at) {
            failures.push(format!(
                "{name}: got {:?} at {got:?}, want {reason:?} at {at:?}",
                o.reason
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// The plant reports another lockstep period in 0x2130:2 (changed in flight: the emulator
/// does not fill 0x2130 itself yet): `ConfigMismatch` at bring-up.
#[test]
fn stop_config_mismatch_lockstep_period() {
    let mut p = Pair::new(0);
    p.on_to_master(|_, f| {
        if f.id() == 0x581 && is_upload_reply(f) && f.data()[1..4] == [0x30, 0x21, 1] {
            Fate::Replace(with_value(f, 1))
        } else if f.id() == 0x581 && is_upload_reply(f) && f.data()[1..4] == [0x30, 0x21, 2] {
            Fate::Replace(with_value(f, 2000))
        } else {
            Fate::Pass
        }
    });
    let (o, _) = finish_and_settle(p, STOP_MAX_STEPS);
    expect_stop(
        &o,
        StopReason::ConfigMismatch {
            node: 1,
            what: ConfigItem::LockstepPeriod,
            plant: 2000,
            target: 1000,
        },
        At::Abs(4),
        0,
    );
}

/// A controller that commands the cascade's torque, then NaN from run-phase cycle `nan_at`.
struct NanAfter {
    inner: Box<dyn target_rt::controller::Controller>,
    steps: u64,
    nan_at: u64,
}

impl target_rt::controller::Controller for NanAfter {
    fn name(&self) -> &'static str {
        "nan-after"
    }
    fn configure(
        &mut self,
        _cfg: &target_rt::controller::ControllerConfig<'_>,
    ) -> Result<(), target_rt::controller::ControllerError> {
        Ok(())
    }
    fn start(&mut self, input: &target_rt::controller::CycleInput<'_>) {
        self.inner.start(input);
    }
    fn step(
        &mut self,
        input: &target_rt::controller::CycleInput<'_>,
        out: &mut [target_rt::controller::AxisCommand],
    ) -> Result<(), target_rt::controller::ControllerFault> {
        self.steps += 1;
        self.inner.step(input, out)?;
        if self.steps >= self.nan_at {
            out[1] = target_rt::controller::AxisCommand::Torque(f64::NAN);
        }
        Ok(())
    }
    fn stop(&mut self) {
        self.inner.stop();
    }
    fn apply_params(
        &mut self,
        p: &target_rt::app::AppParams,
    ) -> Result<(), target_rt::controller::ControllerFault> {
        self.inner.apply_params(p)
    }
}

/// A controller's NaN command never reaches a drive: the cycle it appears in stops the run
/// with the controlled stop (the master's quick stop, torque 0 from that cycle), the fault is
/// kept for the report, and every axis ends safe in the plant's truth.
#[test]
fn a_nan_controller_command_ends_in_the_controlled_stop() {
    let mut p = Pair::new(16_384);
    let params = p.opts.params.clone();
    let inner = target_rt::controller::builtin(
        target_rt::controller::ControllerChoice::Cascade,
        &target_rt::controller::ControllerConfig {
            axes: 2,
            period_s: params.period_s,
            params: &params,
        },
    )
    .unwrap();
    p.app = RigApp::with_controller(
        params,
        2,
        None,
        Box::new(NanAfter {
            inner,
            steps: 0,
            nan_at: 300,
        }),
    )
    .unwrap();
    p.run_to_run_phase(10_000);
    let run_cycle = p.master.cycle();
    let stopped = p
        .run_until(1_000, |p| p.master.phase() == Phase::Stopped)
        .expect("stopped");
    // Stopped in the cycle of the 300th step (the app runs after end_cycle).
    assert!(
        (298..=302).contains(&stopped),
        "stopped after {stopped} steps"
    );
    assert_eq!(
        p.app.controller_fault(),
        Some(target_rt::controller::ControllerFault::NonFinite { axis: 1 })
    );
    assert_eq!(p.master.stop_reason(), Some(StopReason::ControllerFault));
    assert!(p.master.stop_cycle().unwrap() >= run_cycle);
    for i in 0..2 {
        assert_eq!(p.app.signals(i).unwrap().torque_cmd, 0.0, "axis {i}");
    }
    let (o, _) = finish_and_settle(p, 5_000);
    assert!(o.reached_run);
}

// ---------------------------------------------------------------------------------------------
// Bumpless starts (issue 24)
// ---------------------------------------------------------------------------------------------

/// What the plant's truth shows of one start: the 0.5 s after every drive reached OPERATION
/// ENABLED.
#[derive(Debug, Clone, Copy, Default)]
struct StartSeen {
    /// Joint angle at the enable (rad), per axis.
    theta0: [f64; 2],
    /// |true gravity torque| at the enable (N·m): what holding the arm takes.
    hold: [f64; 2],
    /// Peak |joint-side drive torque| in the window (N·m).
    peak_torque: [f64; 2],
    /// Peak |omega| in the window (rad/s).
    peak_omega: [f64; 2],
}

/// The criterion: peak torque <= 1.5 x hold + 2 N·m, |omega| <= 0.2 rad/s.
fn start_ok(s: &StartSeen, i: usize) -> bool {
    s.peak_torque[i] <= 1.5 * s.hold[i] + 2.0 && s.peak_omega[i] <= 0.2
}

/// Runs target-rt's whole process life (bring-up, `opts.max_cycles`, controlled stop) on the
/// pair's plant, then lets the plant settle with the brakes engaged; judges the start from
/// the truth.
fn run_one_start(p: &mut Pair, opts: RunOptions) -> StartSeen {
    p.restart_target(opts);
    let window = (0.5 / p.period_s()).round() as u64;
    let mut seen = StartSeen::default();
    let mut since_enable: Option<u64> = None;
    for _ in 0..200_000 {
        p.step();
        let t = *p.emu.last_truth();
        let all_oe = (0..2).all(|i| t.statusword[i] & OE_MASK.0 == OE_MASK.1);
        if since_enable.is_none() && all_oe {
            since_enable = Some(0);
            for i in 0..2 {
                seen.theta0[i] = t.axes[i].theta;
                seen.hold[i] = t.axes[i].tau_gravity.abs();
            }
        }
        if let Some(n) = since_enable.as_mut() {
            if *n <= window {
                for i in 0..2 {
                    seen.peak_torque[i] = seen.peak_torque[i].max(t.axes[i].motor_torque_nm.abs());
                    seen.peak_omega[i] = seen.peak_omega[i].max(t.axes[i].omega.abs());
                }
            }
            *n += 1;
        }
        if p.finished {
            break;
        }
    }
    assert!(p.finished, "the run did not end");
    assert!(since_enable.is_some(), "never enabled");
    assert_eq!(p.master.stop_reason(), Some(StopReason::Requested));
    p.settle_plant(500).expect("every axis safe after the run");
    seen
}

/// Options for one restart: lockstep, `controller`, every axis holding `target` (rad).
fn restart_opts(controller: target_rt::controller::ControllerChoice, target: f64) -> RunOptions {
    let url = "udp://239.74.163.2:43113".parse().expect("url");
    let mut opts = RunOptions::new(url);
    opts.mode = target_rt::runner::Mode::Lockstep;
    opts.params.controller = controller;
    opts.params.references = vec![target_rt::reference::Reference::Hold { theta: target }; 2];
    // Long enough for the blend of the largest step (0.75 rad at 0.18 rad/s: 8 s) to end.
    opts.max_cycles = Some(16_000);
    opts
}

/// Issue 24, "every restart yanks the arm": ten target-rt processes one after the other on
/// one plant, each holding a new angle, so every start begins where the last run's brakes
/// left the arm (spread over +-0.5 rad, both axes); for each built-in controller the
/// plant's truth shows, in the 0.5 s after the enable, a peak joint torque of at most
/// 1.5 x the holding torque + 2 N·m and |omega| <= 0.2 rad/s. The report side (start offset,
/// blend) is checked against the truth's start angle.
#[test]
fn ten_restarts_from_spread_positions_start_bumpless() {
    use target_rt::controller::ControllerChoice;
    let targets = [0.35, -0.15, 0.5, 0.05, -0.45, 0.2, -0.3, 0.45, -0.05, 0.3];
    for controller in [
        ControllerChoice::Cascade,
        ControllerChoice::Impedance,
        ControllerChoice::Admittance,
    ] {
        let mut p = Pair::new(0);
        let mut starts = Vec::new();
        let mut failures = Vec::new();
        for (n, &target) in targets.iter().enumerate() {
            let s = run_one_start(&mut p, restart_opts(controller, target));
            let rep = p.app.starts();
            for (i, st) in rep.iter().enumerate().take(2) {
                let st = st.expect("the axis started");
                // The report names the start: the measured angle and the offset to the
                // reference (the encoder against the truth: within a few counts).
                assert!(
                    (st.theta0_rad - s.theta0[i]).abs() < 2e-3,
                    "{controller:?} start {n} axis {i}: report {st:?} truth {s:?}"
                );
                assert!((st.offset_rad - (st.theta0_rad - target)).abs() < 1e-9);
                assert!(st.blend_s >= 1.875 * st.offset_rad.abs() / 0.18 - 1e-9);
                if !start_ok(&s, i) {
                    failures.push(format!("start {n} axis {i}: {s:?}"));
                }
            }
            eprintln!("{controller:?} start {n} -> {target}: {s:?}");
            starts.push(s);
        }
        assert!(failures.is_empty(), "{controller:?}: {failures:#?}");
        // The starts really were spread (each run moved the arm to its target).
        let th: Vec<f64> = starts.iter().map(|s| s.theta0[0]).collect();
        let (lo, hi) = th
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &t| (a.min(t), b.max(t)));
        assert!(hi - lo > 0.7, "{controller:?}: start angles {th:?}");
        let worst = starts
            .iter()
            .flat_map(|s| (0..2).map(move |i| s.peak_torque[i] - 1.5 * s.hold[i]))
            .fold(f64::MIN, f64::max);
        eprintln!("{controller:?}: worst peak torque - 1.5 x hold = {worst:.3} N·m");
    }
}
