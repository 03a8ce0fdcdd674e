//! The emulated drive's stop ramps, judged from the plant's ground truth (issue 24): a quick
//! stop (0x6085) or a disable operation (slow down ramp, 0x6084) asked while the arm
//! accelerates hard (under a CST torque, a CSV velocity ramp, a CSP position profile) must
//! follow the ramp: no speeding up after the request, at rest within the ramp time plus a
//! tolerance, no reversal, a stopping distance close to the ramp's. In process and lockstep
//! (the plant's `Emulator` fed frames by hand, one SYNC per 1 ms period), so every figure is
//! exact and the same on a loaded machine.

use plant_emulator::drive::{DriveParams, DEFAULT_PROFILE_DECEL, DEFAULT_QUICK_STOP_DECEL};
use plant_emulator::emulator::Emulator;
use rig_can::{CanFrame, Outbox};
use rig_canopen::sdo::expedited_download_request;
use rig_canopen::NodeId;
use rig_physics::{Rig, RigParams};

const PERIOD_S: f64 = 1e-3;
const NODE: u8 = 1;

struct Bench {
    emu: Emulator,
    out: Outbox,
    counts_per_joint_rad: f64,
}

impl Bench {
    fn new() -> Self {
        let params = RigParams::default();
        let drives = DriveParams::for_rig(&params);
        let d = drives[0];
        let counts_per_joint_rad =
            f64::from(d.encoder_counts_per_rev) / (2.0 * std::f64::consts::PI) * d.gear_ratio;
        let rig = Rig::new(params).expect("default rig");
        let mut emu = Emulator::with_rig(rig, &drives, false).expect("emulator");
        emu.set_timing(true, 1000);
        let mut out = Outbox::default();
        emu.boot(0, &mut out);
        let mut b = Self {
            emu,
            out,
            counts_per_joint_rad,
        };
        b.frame(0x000, &[0x01, 0x00]); // NMT start all
        b
    }

    fn frame(&mut self, id: u16, data: &[u8]) {
        self.send(&CanFrame::new(id, data).expect("frame"));
    }

    fn send(&mut self, f: &CanFrame) {
        self.out.clear();
        let t = self.emu.time_s();
        self.emu.on_frame(f, t, Some(PERIOD_S), &mut self.out);
    }

    /// Expedited SDO download to drive 1; panics on an abort (the test's own setup).
    fn sdo(&mut self, index: u16, sub: u8, value: &[u8]) {
        let node = NodeId::new(NODE).expect("node id");
        let req = expedited_download_request(node, index, sub, value).expect("1..=4 bytes");
        self.send(&req);
        let reply = self
            .out
            .iter()
            .find(|f| f.id() == 0x580 + u32::from(NODE))
            .copied()
            .expect("SDO reply");
        assert_eq!(
            reply.data()[0],
            0x60,
            "SDO write {index:#06x}:{sub} refused: {:02x?}",
            reply.data()
        );
    }

    fn controlword(&mut self, cw: u16) {
        self.sdo(0x6040, 0, &cw.to_le_bytes());
    }

    /// One SYNC: the plant advances one period. Returns (theta, omega, alpha) of axis X.
    fn sync(&mut self) -> (f64, f64, f64) {
        self.frame(0x080, &[]);
        let a = self.emu.last_truth().axes[0];
        (a.theta, a.omega, a.alpha)
    }

    fn statusword(&self) -> u16 {
        self.emu.last_truth().statusword[0]
    }
}

/// What accelerates the arm before the stop.
#[derive(Debug, Clone, Copy)]
enum Push {
    /// CST: this target torque (per mille of rated torque).
    Torque(i16),
    /// CSV: the target velocity ramps up at 400 counts/s per period (4e5 counts/s², 4.2
    /// rad/s² at the joint) towards this many counts/s.
    Velocity(i32),
    /// CSP: the position target follows that same velocity ramp.
    Position(i32),
}

/// How the stop is asked for.
#[derive(Debug, Clone, Copy)]
enum Stop {
    /// Controlword 0x0002 (quick stop, 0x605A = 2: the 0x6085 ramp, then switch on disabled).
    Quick,
    /// Controlword 0x0007 (disable operation, 0x605C = 1: the 0x6084 ramp).
    DisableOperation,
}

struct Outcome {
    omega0: f64,
    alpha0: f64,
    ramp_s: f64,
    ramp_rad: f64,
    peak_omega: f64,
    min_omega: f64,
    distance: f64,
    rest_after_s: Option<f64>,
}

/// Enables drive 1 in the mode of `push`, lets the brake open, then pushes until the arm
/// reaches `omega_at_stop` rad/s and asks for `stop`. Follows the truth for 1 s after the
/// request.
fn stop_while_accelerating(push: Push, omega_at_stop: f64, stop: Stop) -> Outcome {
    let mut b = Bench::new();
    let mode = match push {
        Push::Torque(_) => 10,
        Push::Velocity(_) => 9,
        Push::Position(_) => 8,
    };
    b.sdo(0x6060, 0, &[mode]);
    b.sdo(0x6071, 0, &0i16.to_le_bytes());
    for cw in [0x06, 0x07, 0x0F] {
        b.controlword(cw);
        b.sync();
    }
    // The brake release delay and a settled hold at 0 torque (gravity is 0 at theta = 0).
    for _ in 0..300 {
        b.sync();
    }
    assert_eq!(b.statusword() & 0x6F, 0x27, "operation enabled");
    let (mut velocity, mut position) = (0.0f64, 0.0f64);
    let mut last = b.sync();
    for _ in 0..2000 {
        if last.1.abs() >= omega_at_stop {
            break;
        }
        match push {
            Push::Torque(t) => b.sdo(0x6071, 0, &t.to_le_bytes()),
            Push::Velocity(v) | Push::Position(v) => {
                let top = f64::from(v.unsigned_abs());
                velocity = (velocity + f64::from(v.signum()) * 400.0).clamp(-top, top);
                position += velocity * PERIOD_S;
                if matches!(push, Push::Velocity(_)) {
                    b.sdo(0x60FF, 0, &(velocity as i32).to_le_bytes());
                } else {
                    b.sdo(0x607A, 0, &(position as i32).to_le_bytes());
                }
            }
        }
        last = b.sync();
    }
    let (theta0, omega0, alpha0) = last;
    assert!(
        omega0.abs() >= omega_at_stop,
        "the arm never reached {omega_at_stop} rad/s (omega {omega0})"
    );
    let (decel_counts, cw) = match stop {
        Stop::Quick => (f64::from(DEFAULT_QUICK_STOP_DECEL), 0x0002),
        Stop::DisableOperation => (f64::from(DEFAULT_PROFILE_DECEL), 0x0007),
    };
    let decel = decel_counts / b.counts_per_joint_rad;
    let ramp_s = omega0.abs() / decel;
    let ramp_rad = omega0 * omega0 / (2.0 * decel);
    b.controlword(cw);
    let sign = omega0.signum();
    let (mut peak, mut min) = (omega0 * sign, omega0 * sign);
    let mut theta_end = theta0;
    let mut rest_after_s = None;
    for k in 1..=1000 {
        let (theta, omega, _) = b.sync();
        let w = omega * sign;
        peak = peak.max(w);
        min = min.min(w);
        theta_end = theta;
        // Held still: on the brake (or the drive's hold at rest), not just slow.
        if rest_after_s.is_none() && omega.abs() < 0.002 {
            rest_after_s = Some(k as f64 * PERIOD_S);
        }
    }
    Outcome {
        omega0,
        alpha0,
        ramp_s,
        ramp_rad,
        peak_omega: peak,
        min_omega: min,
        distance: (theta_end - theta0) * sign,
        rest_after_s,
    }
}

fn check(name: &str, o: &Outcome) {
    eprintln!(
        "{name}: omega0 {:.3} rad/s, alpha0 {:.1} rad/s2, ramp {:.1} ms / {:.2} mrad; \
         peak {:.3} rad/s, min {:.4} rad/s, distance {:.2} mrad, at rest after {:?} ms",
        o.omega0,
        o.alpha0,
        o.ramp_s * 1e3,
        o.ramp_rad * 1e3,
        o.peak_omega,
        o.min_omega,
        o.distance * 1e3,
        o.rest_after_s.map(|s| s * 1e3)
    );
    let w0 = o.omega0.abs();
    assert!(
        o.alpha0 * o.omega0 > 0.0,
        "{name}: the arm was accelerating"
    );
    // The ramp starts from the speed at the request: the velocity estimate lags a little (1 ms
    // window, one period to latch the controlword), so allow 5 % over.
    assert!(
        o.peak_omega <= 1.05 * w0 + 0.01,
        "{name}: sped up after the stop request: {:.3} > {:.3} rad/s",
        o.peak_omega,
        w0
    );
    let rest = o
        .rest_after_s
        .unwrap_or_else(|| panic!("{name}: not at rest 1 s after the request"));
    // Ramp time plus 100 ms (the bound): the drive's rest window (5 ms) and settling.
    // Measured: the ramp time + 0..5.4 ms. The whole demand as the stop loop's integral
    // preset (the accelerating torque included; before issue 24's fix) took 248 ms for a
    // 48 ms ramp.
    assert!(
        rest <= o.ramp_s + 0.100,
        "{name}: at rest after {:.1} ms, the ramp takes {:.1} ms",
        rest * 1e3,
        o.ramp_s * 1e3
    );
    assert!(
        o.min_omega >= -0.02,
        "{name}: reversed at {:.4} rad/s",
        o.min_omega
    );
    // The ramp's distance plus 10 % and 3 mrad (the velocity estimate's lag at the request
    // and the settling). The old preset: 30.7 mrad for a 12.1 mrad ramp.
    assert!(
        o.distance <= 1.1 * o.ramp_rad + 0.003 && o.distance >= 0.0,
        "{name}: stopped after {:.2} mrad, the ramp needs {:.2} mrad",
        o.distance * 1e3,
        o.ramp_rad * 1e3
    );
}

#[test]
fn quick_stop_while_accelerating_follows_the_ramp() {
    for (torque, omega) in [(1500, 0.5), (-1500, 0.5), (3000, 0.8)] {
        let o = stop_while_accelerating(Push::Torque(torque), omega, Stop::Quick);
        check(&format!("quick stop, CST {torque} permille"), &o);
    }
}

#[test]
fn disable_operation_while_accelerating_follows_the_slow_down_ramp() {
    for (torque, omega) in [(1500, 0.5), (-1500, 0.5)] {
        let o = stop_while_accelerating(Push::Torque(torque), omega, Stop::DisableOperation);
        check(&format!("disable operation, CST {torque} permille"), &o);
    }
}

/// The same stops in CSV and CSP: their velocity loop's integral also holds the accelerating
/// torque (no feed-forward there), so the stop's integral starts from the observed load too.
#[test]
fn stops_in_csv_and_csp_follow_their_ramps() {
    for push in [
        Push::Velocity(60_000),
        Push::Velocity(-60_000),
        Push::Position(60_000),
        Push::Position(-60_000),
    ] {
        for stop in [Stop::Quick, Stop::DisableOperation] {
            let o = stop_while_accelerating(push, 0.5, stop);
            check(&format!("{stop:?}, {push:?}"), &o);
        }
    }
}
