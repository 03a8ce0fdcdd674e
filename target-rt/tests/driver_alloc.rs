//! The cycle driver's per-cycle path (`CycleDriver::cycle`, what `run_loop` runs every cycle)
//! allocates nothing, in realtime and in lockstep, over a real `CanBus` (an in-memory hub
//! through `SocketBus`), counted by a global allocator while armed. (The lockstep harness in
//! tests/tests/harness.rs counts it against the emulator as well.)

use std::sync::atomic::AtomicBool;

use rig_can::{CanBus, CanFrame, MemoryHub};
use rig_rt::alloc_count::{self, CountingAlloc};
use rig_rt::clock::{Clock, MockClock};
use rig_rt::cycle::{CycleTiming, Mode};
use rig_rt::time::Micros;
use target_rt::cycle::{CycleDriver, CycleEnd, CycleIo, FeedbackWait, SocketBus};
use target_rt::master::{Master, MasterConfig, Phase};
use target_rt::runner::{CycleApp, CycleTelemetry, LoopConfig};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

// A mock clock that moves 100 us per reading, so that every wait window ends.
struct Ticking(MockClock);

impl Clock for Ticking {
    fn now_ns(&self) -> u64 {
        self.0.advance(100_000);
        self.0.now_ns()
    }
    fn sleep_until(&self, deadline_ns: u64) {
        self.0.sleep_until(deadline_ns);
    }
}

struct Idle;

impl CycleApp for Idle {
    fn step(&mut self, _cycle: u64, _t_s: f64, _master: &mut Master) {}
}

fn run(mode: Mode) {
    let hub = MemoryHub::new();
    let mut port = hub.connect();
    let mut peer = hub.connect();
    let cfg = MasterConfig::default();
    let nodes: Vec<u8> = cfg.drives.iter().copied().chain(cfg.sensor).collect();
    let mut master = Master::new(cfg).unwrap();
    let loop_cfg = LoopConfig {
        timing: CycleTiming {
            mode,
            period: Micros(1000),
        },
        max_cycles: None,
        ..LoopConfig::default()
    };
    let clock = Ticking(MockClock::new(0));
    let telemetry = CycleTelemetry::new();
    let stop = AtomicBool::new(false);
    let mut app = Idle;
    let mut driver = CycleDriver::new(&clock, FeedbackWait::UntilComplete);
    let mut bus = SocketBus(&mut port);
    let mut io = CycleIo {
        bus: &mut bus,
        clock: &clock,
        master: &mut master,
        app: &mut app,
        stop: &stop,
        telemetry: &telemetry,
    };
    // One cycle unarmed (first-use initialisation; the master's NMT reset), then the nodes'
    // boot-ups wait for the next drain (the master goes on to configure them), then 300
    // cycles counted.
    driver.cycle(&mut io, &loop_cfg, true);
    for &n in &nodes {
        peer.send(&CanFrame::new(0x700 + u16::from(n), &[0]).unwrap())
            .unwrap();
    }
    let (counts, ends) = alloc_count::count(|| {
        let mut ends = 0;
        for _ in 0..300 {
            if driver.cycle(&mut io, &loop_cfg, true) == CycleEnd::Done {
                ends += 1;
            }
        }
        ends
    });
    assert_eq!(counts.allocations, 0, "{mode:?}: {counts:?}");
    assert_eq!(ends, 0);
    // The cycles were real: the boot-ups were taken, the bring-up requests went out.
    assert_ne!(io.master.phase(), Phase::WaitBoot, "{mode:?}");
    let mut sdo_requests = 0;
    while let Ok(Some(rx)) = peer.try_recv() {
        if (0x601..=0x67F).contains(&rx.frame.id()) {
            sdo_requests += 1;
        }
    }
    assert!(sdo_requests > 0, "{mode:?}: no SDO request reached the bus");
    if mode == Mode::Realtime {
        // Realtime counts its cycles through bring-up.
        assert_eq!(driver.k(), 301);
    }
}

#[test]
fn the_cycle_driver_does_not_allocate_in_realtime() {
    run(Mode::Realtime);
}

#[test]
fn the_cycle_driver_does_not_allocate_in_lockstep() {
    run(Mode::Lockstep);
}
