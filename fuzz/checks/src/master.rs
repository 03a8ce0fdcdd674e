//! target-rt's `Master` with its application `RigApp`, against the in-process emulator and
//! random frames, drops and corruptions on the bus.

use std::cell::RefCell;
use std::collections::VecDeque;

use arbitrary::{Arbitrary, Unstructured};
use plant_emulator::emulator::Emulator;
use rig_can::{CanFrame, Outbox};
use rig_profile::pdo::DriveRpdo1;
use rig_rt::clock::{Clock, MockClock};
use rig_rt::cycle::{CycleTiming, Mode};
use rig_rt::time::{Micros, Nanos};
use target_rt::app::{AppParams, RigApp};
use target_rt::cycle::{CycleBus, CycleDriver, CycleIo, FeedbackWait, Received};
use target_rt::master::{Arrival, Master, MasterConfig, Phase, StopReason, TimingConfig};
use target_rt::runner::{CycleTelemetry, LoopConfig};

use crate::support::classic;

/// One step of the input sequence.
#[derive(Arbitrary, Debug)]
enum Op {
    /// Lockstep cycles with the emulator as the plant.
    Cycles(u8),
    /// Cycles with a silent plant (nothing answers).
    Silent(u8),
    /// A frame only the master sees (a foreign node, or a forged answer).
    ToMaster { id: u16, data: Vec<u8> },
    /// A frame on the bus: both the master and the plant see it.
    ToBus { id: u16, data: Vec<u8> },
    /// Lose the next `n` plant frames.
    Drop(u8),
    /// XOR `mask` into byte `byte` of the plant frame `nth` from now.
    Corrupt { nth: u8, byte: u8, mask: u8 },
    /// Deliver the plant's frames one cycle late from now on (or on time again).
    Late(bool),
    /// A stop request (signal, HTTP, run bound).
    Stop,
    /// The second signal: disable at once.
    DisableNow,
}

#[derive(Arbitrary, Debug)]
struct Input {
    /// Clean cycles first (so that most inputs reach the run phase).
    warm: u8,
    ops: Vec<Op>,
}

struct Bench {
    master: Master,
    app: RigApp,
    /// target-rt's cycle protocol (the runner's order), on a hand-driven clock.
    driver: CycleDriver,
    clock: MockClock,
    loop_cfg: LoopConfig,
    telemetry: CycleTelemetry,
    now_us: u64,
    net: Net,
}

/// The bus with the emulator on it and the invariant checks of everything the master sends.
struct Net {
    emu: Emulator,
    cfg: MasterConfig,
    out: Outbox,
    plant_out: Outbox,
    /// Plant frames on their way to the master.
    to_master: VecDeque<CanFrame>,
    late: VecDeque<CanFrame>,
    is_late: bool,
    drop: u32,
    corrupt: Option<(u32, u8, u8)>,
    /// This cycle: the plant answers (not a silent cycle).
    plant: bool,
    /// This cycle: the plant's periodic work done.
    polled: bool,
    /// Frames the master may still take this drain (a storm ends the cycle's delivery).
    budget: u32,
    /// The master's phase when last seen.
    phase: Phase,
    /// Invariant state.
    configured: bool,
    stop: Option<StopReason>,
    /// end_cycle calls since the stop.
    ends_since_stop: u32,
    /// Seed recording: every frame on the bus.
    recording: bool,
    log: Vec<CanFrame>,
    /// The master's frames being checked (kept for its capacity).
    scratch: Vec<CanFrame>,
}

thread_local! {
    // The plant right after its boot-up, and the boot-up frames: built once per thread
    // (building the emulator's dictionaries costs more than many cycles), copied per input.
    static BOOTED: (Emulator, Outbox) = {
        let mut emu = crate::emulator::new_emulator();
        emu.set_timing(true, 1000);
        let mut out = Outbox::default();
        emu.boot(0, &mut out);
        (emu, out)
    };
}

thread_local! {
    // The bench after `warm` clean cycles, for each `warm` asked for so far: the state after
    // the warm-up depends on `warm` alone, so each input starts from a copy instead of
    // running the bring-up and warm-up again (`frames_trace` holds the copy to the fresh run).
    static WARMED: RefCell<Vec<Option<Bench>>> =
        RefCell::new((0..=usize::from(u8::MAX)).map(|_| None).collect());
}

/// A copy of the bench after `warm` clean cycles, from the nearest state cached before
/// (every state walked through on the way is cached too).
fn warmed(warm: u8) -> Bench {
    WARMED.with(|cache| {
        let mut cache = cache.borrow_mut();
        let w = usize::from(warm);
        let (mut k, mut b) = (0..=w)
            .rev()
            .find_map(|k| cache[k].as_ref().map(|b| (k, b.copy())))
            .unwrap_or_else(|| (0, Bench::new()));
        if cache[k].is_none() {
            cache[k] = Some(b.copy());
        }
        while k < w {
            b.cycle(true);
            k += 1;
            cache[k] = Some(b.copy());
        }
        b
    })
}

fn is_enable_operation(cw: u16) -> bool {
    // Enable operation: bits 0-3 set, fault reset (7) clear (CiA 402 table 5).
    cw & 0x008F == 0x000F
}

impl Bench {
    fn new() -> Self {
        let cfg = MasterConfig {
            timing: Some(TimingConfig {
                lockstep: true,
                period_us: 1000,
            }),
            ..MasterConfig::default()
        };
        let master = Master::new(cfg.clone()).expect("master");
        // No dwell at the measured pose: the short runs the fuzzer makes reach motion.
        let mut params = AppParams::default();
        params.start.dwell_s = 0.0;
        let app = RigApp::new(params, 2, None).expect("app");
        let (emu, plant_out) = BOOTED
            .with(|(emu, out)| (emu.try_clone().expect("the native rig clones"), out.clone()));
        let clock = MockClock::new(0);
        let loop_cfg = LoopConfig {
            timing: CycleTiming {
                mode: Mode::Lockstep,
                period: Micros(1000),
            },
            max_cycles: None,
            ..LoopConfig::default()
        };
        let mut net = Net {
            emu,
            cfg,
            out: Outbox::default(),
            plant_out: Outbox::default(),
            to_master: VecDeque::new(),
            late: VecDeque::new(),
            is_late: false,
            drop: 0,
            corrupt: None,
            plant: true,
            polled: false,
            budget: DELIVERY_BUDGET,
            phase: Phase::WaitBoot,
            configured: false,
            stop: None,
            ends_since_stop: 0,
            recording: false,
            log: Vec::new(),
            scratch: Vec::new(),
        };
        net.queue_plant(&plant_out);
        Self {
            master,
            app,
            driver: CycleDriver::new(&clock, FeedbackWait::UntilQuiet),
            clock,
            loop_cfg,
            telemetry: CycleTelemetry::new(),
            now_us: 0,
            net,
        }
    }

    /// A copy of the whole bench: master, application, emulator, bus and invariant state.
    fn copy(&self) -> Self {
        // A clock of its own: a clone of the mock would share its time.
        let clock = MockClock::new(self.clock.now_ns());
        Self {
            master: self.master.clone(),
            app: self
                .app
                .try_clone()
                .expect("the bench's application is not wired"),
            driver: self.driver.clone(),
            clock,
            loop_cfg: self.loop_cfg.clone(),
            telemetry: CycleTelemetry::new(),
            now_us: self.now_us,
            net: self.net.copy(),
        }
    }
}

impl Net {
    fn copy(&self) -> Self {
        Self {
            emu: self.emu.try_clone().expect("the native rig clones"),
            cfg: self.cfg.clone(),
            out: self.out.clone(),
            plant_out: self.plant_out.clone(),
            to_master: self.to_master.clone(),
            late: self.late.clone(),
            is_late: self.is_late,
            drop: self.drop,
            corrupt: self.corrupt,
            plant: self.plant,
            polled: self.polled,
            budget: self.budget,
            phase: self.phase,
            configured: self.configured,
            stop: self.stop,
            ends_since_stop: self.ends_since_stop,
            recording: self.recording,
            log: self.log.clone(),
            scratch: Vec::with_capacity(self.scratch.capacity()),
        }
    }

    fn queue_plant(&mut self, out: &Outbox) {
        for f in out.iter() {
            if self.drop > 0 {
                self.drop -= 1;
                continue;
            }
            let mut f = *f;
            if let Some((nth, byte, mask)) = self.corrupt {
                if nth == 0 {
                    let mut d = [0u8; 8];
                    let n = f.len().min(8);
                    d[..n].copy_from_slice(&f.data()[..n]);
                    if n > 0 {
                        d[usize::from(byte) % n] ^= mask;
                    }
                    f = classic(f.id() as u16, &d[..n]);
                    self.corrupt = None;
                } else {
                    self.corrupt = Some((nth - 1, byte, mask));
                }
            }
            if self.recording {
                self.log.push(f);
            }
            if self.is_late {
                self.late.push_back(f);
            } else {
                self.to_master.push_back(f);
            }
        }
    }

    /// Checks what the master sends; delivers it to the plant if `plant`.
    fn master_sent(&mut self, out: &Outbox, plant: bool) {
        let mut frames = std::mem::take(&mut self.scratch);
        frames.clear();
        frames.extend(out.iter().copied());
        if matches!(self.phase, Phase::Enable | Phase::Run) {
            self.configured = true;
        }
        for f in &frames {
            self.check_sent(f);
            if self.recording {
                self.log.push(*f);
            }
            if plant {
                self.plant_out.clear();
                self.emu
                    .on_frame(f, self.emu.time_s(), Some(1e-3), &mut self.plant_out);
                let po = std::mem::take(&mut self.plant_out);
                self.queue_plant(&po);
                self.plant_out = po;
            }
        }
        self.scratch = frames;
    }

    fn check_sent(&self, f: &CanFrame) {
        assert!(!f.is_extended() && !f.is_remote() && f.len() <= 8, "{f:?}");
        let id = f.id();
        if id == 0 && f.data().first() == Some(&0x01) {
            assert!(
                self.stop.is_none(),
                "NMT start after the stop ({:?})",
                self.stop
            );
        }
        let drive = self.cfg.drives.iter().any(|n| id == 0x200 + u32::from(*n));
        if !drive {
            return;
        }
        let cmd = DriveRpdo1::decode(f.data()).expect("the master's RPDO1 has 5 bytes");
        let limit = i32::from(self.cfg.max_torque_permille);
        assert!(
            i32::from(cmd.target_torque).abs() <= limit,
            "torque command {} beyond the configured limit {limit} (phase {:?})",
            cmd.target_torque,
            self.phase
        );
        if is_enable_operation(cmd.controlword) {
            assert!(
                self.configured,
                "enable operation 0x{:04X} before bring-up completed (phase {:?})",
                cmd.controlword, self.phase
            );
            // Master::stop sets the stop controlword at once, so no RPDO sent after the stop
            // enables (a finding of this target, fixed: docs/fuzzing.md, "Findings").
            assert!(
                self.stop.is_none(),
                "enable operation {} cycles after the stop ({:?})",
                self.ends_since_stop,
                self.stop
            );
        }
        if self.stop.is_some() {
            assert_eq!(cmd.target_torque, 0, "torque after the stop");
        }
        if self.phase != Phase::Run {
            assert_eq!(cmd.target_torque, 0, "torque outside the run phase");
        }
    }

    fn check_state(&mut self, master: &Master) {
        let phase = master.phase();
        self.phase = phase;
        if let Some(s) = self.stop {
            assert_eq!(
                phase,
                Phase::Stopped,
                "a stop was undone: {s:?} then {phase:?}"
            );
            assert_eq!(master.stop_reason(), Some(s), "the stop reason changed");
        } else if let Some(s) = master.stop_reason() {
            assert_eq!(phase, Phase::Stopped);
            self.stop = Some(s);
        }
        if matches!(phase, Phase::Enable | Phase::Run) {
            self.configured = true;
        }
    }

    // The next frame for the master, within this drain's budget (a storm of answers ends
    // the cycle's delivery instead of running forever).
    fn deliver(&mut self) -> Option<CanFrame> {
        let f = self.to_master.pop_front()?;
        self.budget = self.budget.saturating_sub(1);
        if self.budget == 0 {
            self.to_master.clear();
        }
        Some(f)
    }
}

/// Frames the master takes per drain at most.
const DELIVERY_BUDGET: u32 = 256;

// A fast plant inside the feedback window: everything the master sends goes to the emulator
// at once, its periodic work runs when the window opens, its answers go back until the bus
// is quiet. A silent cycle loses everything.
impl CycleBus for Net {
    fn poll(&mut self) -> Received {
        if !self.plant {
            self.to_master.clear();
            return Received::Nothing;
        }
        self.deliver().map_or(Received::Nothing, Received::Frame)
    }

    fn recv_timeout(&mut self, _timeout: Nanos) -> Received {
        if !self.plant {
            self.to_master.clear();
            return Received::Ended;
        }
        if !self.polled {
            self.polled = true;
            self.budget = DELIVERY_BUDGET;
            self.plant_out.clear();
            self.emu.poll(self.emu.time_s(), &mut self.plant_out);
            let po = std::mem::take(&mut self.plant_out);
            self.queue_plant(&po);
            self.plant_out = po;
        }
        self.deliver().map_or(Received::Ended, Received::Frame)
    }

    fn send(&mut self, out: &Outbox) -> u64 {
        let plant = self.plant;
        self.master_sent(out, plant);
        0
    }

    fn observe(&mut self, master: &Master) {
        self.check_state(master);
    }
}

impl Bench {
    fn cycle(&mut self, plant: bool) {
        let bringup = matches!(self.master.phase(), Phase::WaitBoot | Phase::Configure);
        if bringup {
            // The runner's lockstep bring-up runs on wall time: 1 ms per pass here.
            self.clock.advance(1_000_000);
        }
        // Late frames (from the previous cycle) arrive before this cycle's SYNC.
        let net = &mut self.net;
        net.to_master.extend(net.late.drain(..));
        net.plant = plant;
        net.polled = false;
        net.budget = DELIVERY_BUDGET;
        let stop = std::sync::atomic::AtomicBool::new(false);
        self.driver.cycle(
            &mut CycleIo {
                bus: &mut self.net,
                clock: &self.clock,
                master: &mut self.master,
                app: &mut self.app,
                stop: &stop,
                telemetry: &self.telemetry,
            },
            &self.loop_cfg,
            true,
        );
        self.now_us = self.driver.now().get();
        if self.net.stop.is_some() {
            self.net.ends_since_stop += 1;
        }
        self.net.check_state(&self.master);
    }

    // A frame handed to the master between cycles (after the last SYNC: not late).
    fn hand_to_master(&mut self, f: &CanFrame) {
        let mut out = Outbox::default();
        self.master
            .on_frame(f, self.now_us, Arrival::InCycle, &mut out);
        self.net.check_state(&self.master);
        self.net.master_sent(&out, true);
    }

    fn op(&mut self, op: &Op) {
        match op {
            Op::Cycles(n) => (0..*n % 64 + 1).for_each(|_| self.cycle(true)),
            Op::Silent(n) => (0..*n % 32 + 1).for_each(|_| self.cycle(false)),
            Op::ToMaster { id, data } => self.hand_to_master(&classic(*id, data)),
            Op::ToBus { id, data } => {
                let f = classic(*id, data);
                let net = &mut self.net;
                net.plant_out.clear();
                net.emu
                    .on_frame(&f, net.emu.time_s(), Some(1e-3), &mut net.plant_out);
                let po = std::mem::take(&mut net.plant_out);
                net.queue_plant(&po);
                net.plant_out = po;
                self.hand_to_master(&f);
            }
            Op::Drop(n) => self.net.drop = u32::from(*n % 16),
            Op::Corrupt { nth, byte, mask } => {
                self.net.corrupt = Some((u32::from(*nth % 32), *byte, (*mask).max(1)))
            }
            Op::Late(on) => self.net.is_late = *on,
            Op::Stop => self.master.stop(StopReason::Requested, self.now_us),
            Op::DisableNow => self.master.disable_now(StopReason::Requested, self.now_us),
        }
        self.net.check_state(&self.master);
    }
}

/// Random bus traffic, drops, corruption, late feedback and stop requests around a
/// master + application + emulator lockstep run: never a panic; never a torque command
/// beyond the configured limit (0x6072), nor a non-zero one outside the run phase or after
/// the stop; never enable operation before bring-up completed; a stop once started is never
/// undone (the phase stays stopped, the reason stays, no enable, no torque, no NMT start).
pub fn frames(data: &[u8]) {
    run_input(data, true, false);
}

/// [`frames`], returning every frame on the bus after the warm-up (master's and plant's, in
/// bus order), or `None` for an input that does not decode. `snapshot`: start from the
/// cached copy of the warmed-up bench (as the fuzz target does), else build the bench and
/// run the warm-up (the two must give the same frames: the replay test compares them).
pub fn frames_trace(data: &[u8], snapshot: bool) -> Option<Vec<CanFrame>> {
    run_input(data, snapshot, true)
}

fn run_input(data: &[u8], snapshot: bool, record: bool) -> Option<Vec<CanFrame>> {
    let mut u = Unstructured::new(data);
    let input = Input::arbitrary(&mut u).ok()?;
    let mut b = if snapshot {
        warmed(input.warm)
    } else {
        let mut b = Bench::new();
        for _ in 0..input.warm {
            b.cycle(true);
        }
        b
    };
    b.net.recording = record;
    let mut cycles = 0usize;
    for op in &input.ops {
        cycles += match op {
            Op::Cycles(n) => usize::from(*n % 64 + 1),
            Op::Silent(n) => usize::from(*n % 32 + 1),
            _ => 0,
        };
        if cycles > 2000 {
            break;
        }
        b.op(op);
    }
    // Whatever happened, a stop ends in a stopped master.
    b.master.stop(StopReason::Requested, b.now_us);
    for _ in 0..5 {
        b.cycle(true);
    }
    assert_eq!(b.master.phase(), Phase::Stopped);
    Some(b.net.log)
}

/// Every frame of a clean lockstep run of `cycles` cycles (bring-up, enable, run), master's
/// and plant's, in bus order: the "recorded run" the seed corpora are made from.
pub fn record_run(cycles: usize) -> Vec<CanFrame> {
    let mut b = Bench::new();
    let mut seen = Vec::new();
    for _ in 0..cycles {
        // Tap the plant side: whatever is queued for the master before it is delivered.
        b.cycle_recorded(&mut seen);
    }
    seen
}

impl Bench {
    fn cycle_recorded(&mut self, seen: &mut Vec<CanFrame>) {
        self.net.recording = true;
        self.cycle(true);
        seen.append(&mut self.net.log);
        self.net.recording = false;
    }
}

/// The phase and the number of RPDOs with a non-zero torque after `cycles` clean cycles (the
/// bench works: the run phase is reached and torque is commanded).
pub fn clean_run(cycles: usize) -> (Phase, usize) {
    let frames = record_run(cycles);
    let mut b = Bench::new();
    for _ in 0..cycles {
        b.cycle(true);
    }
    let torques = frames
        .iter()
        .filter(|f| (f.id() == 0x201 || f.id() == 0x202) && f.len() == 5)
        .filter(|f| DriveRpdo1::decode(f.data()).is_some_and(|c| c.target_torque != 0))
        .count();
    (b.master.phase(), torques)
}

/// The controlwords of drive 1's RPDOs in the cycles right after a stop requested in the run
/// phase (docs/fuzzing.md, "Findings": the first still carries the pre-stop controlword).
pub fn controlwords_after_stop(warm: usize) -> Vec<u16> {
    let mut b = Bench::new();
    for _ in 0..warm {
        b.cycle(true);
    }
    b.master.stop(StopReason::Requested, b.now_us);
    b.net.recording = true;
    for _ in 0..3 {
        b.cycle(true);
    }
    b.net
        .log
        .iter()
        .filter(|f| f.id() == 0x201)
        .filter_map(|f| DriveRpdo1::decode(f.data()))
        .map(|c| c.controlword)
        .collect()
}

/// For the findings: the first warm-up length at which a stop requested in the enable phase
/// is followed by drive 1 entering OPERATION ENABLED; `None` if no such length up to `max`.
pub fn enable_after_stop_in_enable_phase(max: usize) -> Option<usize> {
    for warm in 1..max {
        let mut b = Bench::new();
        for _ in 0..warm {
            b.cycle(true);
        }
        if b.master.phase() != Phase::Enable {
            continue;
        }
        let before = b.net.emu.drives()[0].power_state();
        b.master.stop(StopReason::Requested, b.now_us);
        for _ in 0..3 {
            b.cycle(true);
            let now = b.net.emu.drives()[0].power_state();
            if now == rig_cia402::PowerState::OperationEnabled
                && before != rig_cia402::PowerState::OperationEnabled
            {
                return Some(warm);
            }
        }
    }
    None
}

/// The warm-up and the op cycles (after the 2000 cap) of an input, `None` if it does not
/// decode: the cost of an input is about their sum (for docs/fuzzing.md's figures).
pub fn input_cycles(data: &[u8]) -> Option<(usize, usize)> {
    let mut u = Unstructured::new(data);
    let input = Input::arbitrary(&mut u).ok()?;
    let mut cycles = 0usize;
    for op in &input.ops {
        let n = match op {
            Op::Cycles(n) => usize::from(*n % 64 + 1),
            Op::Silent(n) => usize::from(*n % 32 + 1),
            _ => 0,
        };
        if cycles + n > 2000 {
            break;
        }
        cycles += n;
    }
    Some((usize::from(input.warm), cycles))
}
