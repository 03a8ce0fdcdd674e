//! The cycle scaffold both processes' loops stand on (target-rt's cycle, the plant's bus loop):
//! the timing [`Mode`] and period ([`CycleTiming`]), the published [`LoopState`], frame sending
//! through one reused outbox ([`FrameSender`]) and the counters every loop publishes
//! ([`LoopTelemetry`]). Each loop keeps only what is its own (the master's SYNC cycle, the
//! plant's physics clock).

use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};

use rig_can::{BusStats, CanBus, Outbox};

use crate::time::Micros;

/// Timing mode of a loop (`--mode`); both processes of a run use the same one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Paced by the monotonic clock: target-rt wakes at absolute deadlines, the plant's physics
    /// free-runs against it and samples on SYNC.
    Realtime,
    /// Unpaced and deterministic: each SYNC advances the plant by exactly one period (both
    /// processes must run `--mode lockstep`).
    Lockstep,
}

/// The mode and the period of a loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleTiming {
    /// Realtime or lockstep.
    pub mode: Mode,
    /// The cycle period (target-rt's SYNC period, the plant's servo tick and lockstep step).
    pub period: Micros,
}

impl Default for CycleTiming {
    fn default() -> Self {
        Self {
            mode: Mode::Realtime,
            period: Micros(1000),
        }
    }
}

impl CycleTiming {
    /// True in [`Mode::Lockstep`].
    pub fn lockstep(&self) -> bool {
        self.mode == Mode::Lockstep
    }
}

/// The flags both processes take to meet each other: the bus, the mode, the period
/// (`#[command(flatten)]` into a process's CLI).
#[derive(clap::Args, Debug, Clone)]
pub struct CycleArgs {
    /// CAN bus: udp://GROUP:PORT (userspace, python-can compatible) or socketcan:IFNAME.
    #[arg(long, default_value = rig_can::DEFAULT_BUS_URL)]
    pub bus: String,
    /// realtime: paced by the monotonic clock (target-rt on absolute deadlines, the plant's
    /// physics against it); lockstep: unpaced, one plant period per SYNC. Both processes of a
    /// run use the same.
    #[arg(long, value_enum, default_value_t = Mode::Realtime)]
    pub mode: Mode,
    /// Cycle period in microseconds (both processes of a run use the same).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(100..=100_000))]
    pub period_us: u64,
}

/// `--bus` is not a bus URL.
#[derive(Debug, thiserror::Error)]
#[error("--bus {given}")]
pub struct BusArgError {
    /// What was given.
    pub given: String,
    /// Why it is not a bus.
    #[source]
    pub source: rig_can::BusError,
}

impl CycleArgs {
    /// The mode and the period.
    pub fn timing(&self) -> CycleTiming {
        CycleTiming {
            mode: self.mode,
            period: Micros(self.period_us),
        }
    }

    /// The parsed `--bus`.
    pub fn bus_url(&self) -> Result<rig_can::BusUrl, BusArgError> {
        self.bus.parse().map_err(|source| BusArgError {
            given: self.bus.clone(),
            source,
        })
    }
}

/// Where a loop is, as its telemetry publishes it (`/status` `state`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopState {
    /// Not started yet.
    Starting = 0,
    /// In the loop.
    Running = 1,
    /// The loop ended.
    Finished = 2,
}

impl LoopState {
    /// `starting`, `running` or `finished`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Starting => "starting",
            Self::Running => "running",
            Self::Finished => "finished",
        }
    }
}

/// A [`LoopState`] the loop stores and other threads read (relaxed; RT-safe).
#[derive(Debug, Default)]
pub struct AtomicLoopState(AtomicU8);

impl AtomicLoopState {
    /// Publishes `s`. RT-safe.
    pub fn set(&self, s: LoopState) {
        self.0.store(s as u8, Ordering::Relaxed);
    }
    /// The published state.
    pub fn get(&self) -> LoopState {
        match self.0.load(Ordering::Relaxed) {
            1 => LoopState::Running,
            2 => LoopState::Finished,
            _ => LoopState::Starting,
        }
    }
}

/// A loop's outgoing frames: one fixed-capacity [`Outbox`] reused for every batch, each batch
/// sent in one call (one `sendmmsg` on the UDP bus), failures counted. A frame the full
/// outbox refused was not sent either: it counts as a send error too.
#[derive(Default)]
pub struct FrameSender {
    out: Outbox,
    failed: u64,
}

impl std::fmt::Debug for FrameSender {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameSender")
            .field("queued", &self.out.len())
            .field("send_errors", &self.send_errors())
            .finish()
    }
}

impl FrameSender {
    /// An empty sender.
    pub fn new() -> Self {
        Self::default()
    }

    /// The outbox, emptied, to queue the next batch into. RT-safe.
    pub fn batch(&mut self) -> &mut Outbox {
        self.out.clear();
        &mut self.out
    }

    /// Sends the queued batch (nothing for an empty one). RT-safe.
    pub fn flush<B: CanBus + ?Sized>(&mut self, bus: &mut B) {
        if !self.out.is_empty() {
            self.failed += bus.send_outbox(&self.out);
        }
    }

    /// [`FrameSender::batch`], `fill`, [`FrameSender::flush`]. RT-safe if `fill` is.
    pub fn send<B: CanBus + ?Sized, R>(
        &mut self,
        bus: &mut B,
        fill: impl FnOnce(&mut Outbox) -> R,
    ) -> R {
        let r = fill(self.batch());
        self.flush(bus);
        r
    }

    /// Frames not sent: refused by the bus or by the full outbox.
    pub fn send_errors(&self) -> u64 {
        self.failed + self.out.overflowed()
    }
}

/// The counters every loop publishes for `/status` and `/metrics`: relaxed atomic stores by
/// the loop (RT-safe), loads by the HTTP side. Each process's telemetry adds its own.
#[derive(Debug, Default)]
pub struct LoopTelemetry {
    /// Where the loop is.
    pub state: AtomicLoopState,
    /// Bus frames sent.
    pub tx_frames: AtomicU64,
    /// Bus frames received.
    pub rx_frames: AtomicU64,
    /// Bus frames rejected (undecodable or invalid).
    pub rx_rejected: AtomicU64,
    /// Frames that could not be sent.
    pub send_errors: AtomicU64,
    /// Parameter version in force.
    pub params_version: AtomicU64,
    /// Where that version took effect: target-rt's cycle, the plant's SYNC index.
    pub params_applied_at: AtomicU64,
    /// Snapshots the loop could not apply (in full).
    pub params_apply_errors: AtomicU64,
}

impl LoopTelemetry {
    /// Records that parameter `version` took effect at `at` (cycle or SYNC). RT-safe.
    pub fn note_params_applied(&self, version: u64, at: u64, ok: bool) {
        self.params_version.store(version, Ordering::Relaxed);
        self.params_applied_at.store(at, Ordering::Relaxed);
        if !ok {
            self.params_apply_errors.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The bus counters as both processes' `/metrics` export them: (Prometheus name, help,
    /// counter), in this order.
    pub fn bus_counters(&self) -> [(&'static str, &'static str, &AtomicU64); 4] {
        [
            (
                "send_errors_total",
                "Frames that could not be sent.",
                &self.send_errors,
            ),
            ("bus_tx_frames_total", "CAN frames sent.", &self.tx_frames),
            (
                "bus_rx_frames_total",
                "CAN frames received.",
                &self.rx_frames,
            ),
            (
                "bus_rx_rejected_total",
                "CAN frames rejected as undecodable or invalid.",
                &self.rx_rejected,
            ),
        ]
    }

    /// Publishes the bus counters and the send errors. RT-safe.
    pub fn publish_bus(&self, bus: &BusStats, send_errors: u64) {
        self.tx_frames.store(bus.tx_frames, Ordering::Relaxed);
        self.rx_frames.store(bus.rx_frames, Ordering::Relaxed);
        self.rx_rejected.store(bus.rx_rejected, Ordering::Relaxed);
        self.send_errors.store(send_errors, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_can::{CanFrame, MemoryHub, OUTBOX_CAPACITY};

    #[test]
    fn cycle_args_parse_and_name_a_bad_bus() {
        use clap::Parser;
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            cycle: CycleArgs,
        }
        let c = Cli::parse_from(["x", "--mode", "lockstep", "--period-us", "500"]).cycle;
        assert_eq!(
            c.timing(),
            CycleTiming {
                mode: Mode::Lockstep,
                period: Micros(500)
            }
        );
        assert!(c.bus_url().is_ok());
        assert!(Cli::try_parse_from(["x", "--period-us", "50"]).is_err());
        let bad = Cli::parse_from(["x", "--bus", "nonsense"]).cycle;
        let e = bad.bus_url().unwrap_err();
        assert_eq!(e.to_string(), "--bus nonsense");
        assert!(std::error::Error::source(&e).is_some());
    }

    #[test]
    fn loop_state_round_trips() {
        let s = AtomicLoopState::default();
        assert_eq!(s.get(), LoopState::Starting);
        s.set(LoopState::Running);
        assert_eq!(s.get().as_str(), "running");
        s.set(LoopState::Finished);
        assert_eq!(s.get(), LoopState::Finished);
    }

    #[test]
    fn sender_sends_batches_and_counts_what_the_outbox_refused() {
        let hub = MemoryHub::new();
        let mut a = hub.connect();
        let mut b = hub.connect();
        let mut tx = FrameSender::new();
        let n = tx.send(&mut a, |out| {
            for i in 0..3u8 {
                out.push(CanFrame::new(0x100 + u16::from(i), &[i]).unwrap());
            }
            3
        });
        assert_eq!(n, 3);
        let mut got = 0;
        while let Ok(Some(_)) = b.try_recv() {
            got += 1;
        }
        assert_eq!(got, 3);
        assert_eq!(tx.send_errors(), 0);
        // One batch past the capacity: the extra frames are counted, the rest still go out.
        tx.send(&mut a, |out| {
            for _ in 0..OUTBOX_CAPACITY + 2 {
                out.push(CanFrame::new(0x200, &[]).unwrap());
            }
        });
        assert_eq!(tx.send_errors(), 2);
        let t = LoopTelemetry::default();
        t.publish_bus(&a.stats(), tx.send_errors());
        assert_eq!(t.send_errors.load(Ordering::Relaxed), 2);
        t.note_params_applied(3, 17, false);
        assert_eq!(t.params_applied_at.load(Ordering::Relaxed), 17);
        assert_eq!(t.params_apply_errors.load(Ordering::Relaxed), 1);
    }
}
