//! What the cycle publishes for the HTTP side and the progress bars: [`CycleTelemetry`] (atomic
//! counters) and its [`LiveStatus`] (drive states, the stop reason). A leaf below the runner
//! (which fills it) and the HTTP control plane (which reads it), so neither imports the other.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::Mutex;

use rig_rt::cycle::LoopTelemetry;
use rig_rt::stats::AtomicHistogram;
use serde_json::json;

use crate::master::{DriveLive, LossKind, Master, Phase, StopReason};

/// Counters the cycle publishes for `/status` and `/metrics`: atomics written by the cycle
/// (relaxed stores, RT-safe), read by the HTTP side.
#[derive(Debug, Default)]
pub struct CycleTelemetry {
    /// What every loop publishes: state, bus counters, send errors, parameters in force
    /// (`params_applied_at` is a cycle).
    pub common: LoopTelemetry,
    /// Master [`Phase`] as its [`Phase::code`].
    pub phase: AtomicU8,
    /// Cycles counted (as in the capture's `cycle` column + 1).
    pub cycles: AtomicU64,
    /// Cycles in the run phase.
    pub run_cycles: AtomicU64,
    /// Realtime deadline overruns.
    pub overruns: AtomicU64,
    /// Feedback TPDOs missed in the run phase.
    pub missed_feedback: AtomicU64,
    /// Feedback TPDOs that arrived before the next SYNC was sent, answering an earlier one.
    pub late_feedback: AtomicU64,
    /// Wake-up latency (realtime): actual wake minus deadline.
    pub wake_latency: AtomicHistogram,
    /// Execution time of one cycle (wake to done).
    pub exec: AtomicHistogram,
    /// Drive states and the stop reason for the live view.
    pub live: LiveStatus,
    /// The cycle the loop is parked before (`LoopConfig::hold_at`), 0 when not parked.
    pub held_at: AtomicU64,
}

impl CycleTelemetry {
    /// Zeroed counters (allocates the histograms).
    pub fn new() -> Self {
        Self::default()
    }

    /// The published master phase name (`wait_boot`, ..., `stopped`).
    pub fn phase_name(&self) -> &'static str {
        Phase::from_code(self.phase.load(Ordering::Relaxed)).name()
    }
}

/// Drives the live status shows.
pub const MAX_LIVE_DRIVES: usize = 4;

/// Drive states and the stop reason as the cycle last published them (for `/status`).
#[derive(Debug, Default)]
pub struct LiveStatus {
    // Per drive: node 0..8, NMT heartbeat byte 8..16 (valid 16), statusword 17..33 (valid
    // 33), last EMCY 34..50 (valid 50), its error register 51..59 (valid 59), lost 60..62
    // (1 feedback, 2 heartbeat), published 63.
    drives: [AtomicU64; MAX_LIVE_DRIVES],
    count: AtomicU8,
    stop_set: AtomicBool,
    // Written once by the cycle with try_lock (never waits), read by HTTP.
    stop: Mutex<Option<StopReason>>,
}

fn opt_bits(v: Option<u64>, shift: u32, width: u32) -> u64 {
    v.map_or(0, |x| ((x & ((1 << width) - 1)) | 1 << width) << shift)
}

fn get_bits(w: u64, shift: u32, width: u32) -> Option<u64> {
    ((w >> (shift + width)) & 1 == 1).then(|| (w >> shift) & ((1 << width) - 1))
}

impl LiveStatus {
    /// Stores the master's drive states and, once, its stop reason. RT-safe: relaxed stores
    /// and one `try_lock` (never waits) when the master has stopped.
    pub fn publish(&self, master: &Master) {
        let mut n = 0;
        while n < MAX_LIVE_DRIVES {
            let Some(d) = master.drive_live(n) else { break };
            self.store(n, &d);
            n += 1;
        }
        self.count.store(n as u8, Ordering::Relaxed);
        self.note_stop(master.stop_reason());
    }

    /// Stores drive `i`'s state (ignored past [`MAX_LIVE_DRIVES`]). RT-safe.
    pub fn store(&self, i: usize, d: &DriveLive) {
        let lost = match d.lost {
            None => 0,
            Some(LossKind::Feedback) => 1,
            Some(LossKind::Heartbeat) => 2,
        };
        let w = u64::from(d.node)
            | opt_bits(d.nmt.map(|s| u64::from(s.heartbeat_byte())), 8, 8)
            | opt_bits(d.statusword.map(u64::from), 17, 16)
            | opt_bits(d.last_emcy.map(u64::from), 34, 16)
            | opt_bits(d.error_register.map(u64::from), 51, 8)
            | lost << 60
            | 1 << 63;
        if let Some(slot) = self.drives.get(i) {
            slot.store(w, Ordering::Relaxed);
        }
    }

    /// Records the stop reason the first time there is one. RT-safe: one `try_lock`, retried
    /// at the next call if the HTTP side held the lock.
    pub fn note_stop(&self, reason: Option<StopReason>) {
        if let (false, Some(r)) = (self.stop_set.load(Ordering::Relaxed), reason) {
            if let Ok(mut g) = self.stop.try_lock() {
                *g = Some(r);
                self.stop_set.store(true, Ordering::Relaxed);
            }
        }
    }

    /// Why the run stopped, once the master has stopped. Off the cycle.
    pub fn stop_reason(&self) -> Option<StopReason> {
        self.stop.lock().ok().and_then(|g| *g)
    }

    /// The drives as `/status` shows them. Off the cycle.
    pub fn drives_json(&self) -> Vec<serde_json::Value> {
        let n = usize::from(self.count.load(Ordering::Relaxed)).min(MAX_LIVE_DRIVES);
        self.drives[..n]
            .iter()
            .map(|a| a.load(Ordering::Relaxed))
            .filter(|w| w >> 63 == 1)
            .map(|w| {
                let nmt = get_bits(w, 8, 8)
                    .and_then(|b| rig_canopen::nmt::NmtState::from_heartbeat_byte(b as u8).ok());
                let sw = get_bits(w, 17, 16).map(|s| s as u16);
                let state = sw.and_then(rig_cia402::PowerState::from_statusword);
                let emcy = get_bits(w, 34, 16).map(|c| c as u16);
                json!({
                    "node": w as u8,
                    "nmt": nmt.map_or_else(|| "unknown".to_owned(), |s| snake(&format!("{s:?}"))),
                    "cia402": state.map_or_else(|| "unknown".to_owned(), |s| snake(&format!("{s:?}"))),
                    "statusword": sw.map(|s| format!("0x{s:04X}")),
                    "error_register": get_bits(w, 51, 8).map(|r| format!("0x{r:02X}")),
                    "last_emcy": emcy.map(|c| format!("0x{c:04X}")),
                    "last_emcy_text": emcy.map(crate::master::emcy_text),
                    "lost": match (w >> 60) & 3 { 1 => Some("feedback"), 2 => Some("heartbeat"), _ => None },
                })
            })
            .collect()
    }
}

/// `OperationEnabled` -> `operation_enabled`.
fn snake(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 4);
    for (i, c) in s.chars().enumerate() {
        if c.is_ascii_uppercase() {
            if i > 0 {
                out.push('_');
            }
            out.push(c.to_ascii_lowercase());
        } else {
            out.push(c);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// /status's drive badges and stop reason come through the packed atomics.
    #[test]
    fn live_drives_and_stop_reason_round_trip() {
        use rig_canopen::nmt::NmtState;
        let l = LiveStatus::default();
        assert!(l.drives_json().is_empty() && l.stop_reason().is_none());
        l.store(
            0,
            &DriveLive {
                node: 1,
                nmt: Some(NmtState::Operational),
                statusword: Some(0x1237),
                last_emcy: None,
                error_register: None,
                lost: None,
            },
        );
        l.store(
            1,
            &DriveLive {
                node: 2,
                nmt: Some(NmtState::PreOperational),
                statusword: Some(0x0208),
                last_emcy: Some(0x2310),
                error_register: Some(0x03),
                lost: Some(LossKind::Heartbeat),
            },
        );
        l.count.store(2, Ordering::Relaxed);
        let d = l.drives_json();
        assert_eq!(
            d[0],
            json!({"node": 1, "nmt": "operational", "cia402": "operation_enabled",
                "statusword": "0x1237", "error_register": null, "last_emcy": null,
                "last_emcy_text": null, "lost": null})
        );
        assert_eq!(d[1]["nmt"], "pre_operational");
        assert_eq!(d[1]["cia402"], "fault");
        assert_eq!(d[1]["error_register"], "0x03");
        assert_eq!(d[1]["last_emcy"], "0x2310");
        assert_eq!(d[1]["last_emcy_text"], crate::master::emcy_text(0x2310));
        assert_eq!(d[1]["lost"], "heartbeat");
        // The first stop reason stays.
        l.note_stop(None);
        l.note_stop(Some(StopReason::DriveFault {
            node: 2,
            emcy_code: 0x2310,
        }));
        l.note_stop(Some(StopReason::Requested));
        assert_eq!(
            l.stop_reason(),
            Some(StopReason::DriveFault {
                node: 2,
                emcy_code: 0x2310
            })
        );
    }
}
