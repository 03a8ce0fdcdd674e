//! The handoff of validated parameter snapshots from the async side to a hard-timed cycle.
//!
//! Protocol:
//! 1. [`ParamsHandle::patch`] validates a whole batch against the current value, builds a complete
//!    new `Box<P>` and pushes it with its version through an SPSC ring; the new value and version
//!    become current in the same critical section (before any await, so a dropped request
//!    cannot leave them behind the cycle).
//! 2. At each cycle boundary the cycle calls [`ParamsCycleEnd::apply_pending`], which swaps the box
//!    in, sends the old box back through a second ring (so it is freed off the cycle thread) and
//!    pushes an ack `{version, cycle, time_s}` through a third. No lock, no allocation.
//! 3. The async side polls the ack ring with a short tokio sleep and replies with the cycle.
//!    (`tokio::sync::Notify::notify_one` was not used: with a waiter present it takes a mutex and
//!    wakes a task through the scheduler, which is neither lock- nor syscall-free.)
//!
//! If the cycle is not running (never started, or stopped) the change applies at once and the
//! outcome says so; [`ParamsCycleEnd::start`] then picks the newest value up.

use crate::batch::{apply_batch, changed_names, BatchError};
use crate::spec::ParamSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// A snapshot was applied by the cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Applied {
    /// The parameter version now in force.
    pub version: u64,
    /// The cycle number at whose start it took effect.
    pub cycle: u64,
    /// The cycle's time (s) at that boundary.
    pub time_s: f64,
}

/// Where a successful patch took effect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AppliedAt {
    /// The running cycle swapped it in at this boundary.
    Cycle {
        /// Cycle number.
        cycle: u64,
        /// Cycle time (s).
        time_s: f64,
    },
    /// The cycle was not running; the value is in force at once and is picked up on start.
    NotRunning,
    /// The cycle is running but did not acknowledge within the timeout; the snapshot is queued
    /// and takes effect at a later boundary.
    Pending,
    /// Every value in the batch equals the current one: nothing was sent and the version did
    /// not change.
    Unchanged,
}

/// The result of a successful [`ParamsHandle::patch`].
#[derive(Debug, Clone, PartialEq)]
pub struct PatchOutcome {
    /// The new version.
    pub version: u64,
    /// Where it took effect.
    pub applied: AppliedAt,
    /// Names whose values changed, in schema order.
    pub changed: Vec<&'static str>,
}

/// Why a patch was refused. Nothing changed in every case.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PatchError {
    /// `if_match` named another version than the current one.
    #[error("version conflict: If-Match was {expected} but the current version is {current}")]
    Conflict {
        /// The version the client expected.
        expected: u64,
        /// The current version.
        current: u64,
    },
    /// The batch failed validation.
    #[error(transparent)]
    Invalid(#[from] BatchError),
    /// The running cycle never made room for the snapshot (it is stalled).
    #[error("the cycle did not accept the new parameters within {0:?}; nothing changed")]
    Timeout(Duration),
}

/// Tuning of a [`ParamChannel`].
#[derive(Debug, Clone, Copy)]
pub struct ChannelConfig {
    /// Slots in the snapshot ring (and the ack ring); the trash ring gets twice as many.
    pub ring_capacity: usize,
    /// How often a waiting patch polls for the ack.
    pub poll_interval: Duration,
    /// How long a patch waits for the cycle before it reports [`AppliedAt::Pending`].
    pub ack_timeout: Duration,
}

impl Default for ChannelConfig {
    fn default() -> Self {
        Self {
            ring_capacity: 4,
            poll_interval: Duration::from_millis(1),
            ack_timeout: Duration::from_secs(2),
        }
    }
}

struct Snapshot<P> {
    version: u64,
    value: Box<P>,
}

struct State<P> {
    current: P,
    version: u64,
}

struct Shared<P> {
    state: Mutex<State<P>>,
    // Written by the cycle end; `start` sets it under the state lock so a patch's
    // "not running" decision, also taken under that lock, cannot interleave with a start.
    running: AtomicBool,
}

impl<P> Shared<P> {
    fn lock(&self) -> MutexGuard<'_, State<P>> {
        // A panic elsewhere while holding the lock leaves a whole, valid P: keep going.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

struct Writer<P> {
    snap_tx: rtrb::Producer<Snapshot<P>>,
    ack_rx: rtrb::Consumer<Applied>,
    trash_rx: rtrb::Consumer<Box<P>>,
}

impl<P> Writer<P> {
    fn collect_trash(&mut self) {
        while let Ok(old) = self.trash_rx.pop() {
            drop(old);
        }
    }
}

/// Creates the async-side handle and the cycle-side end for one parameter set.
#[derive(Debug)]
pub struct ParamChannel<P> {
    /// Async side (cheap to clone).
    pub handle: ParamsHandle<P>,
    /// Cycle side; move it to the cycle thread.
    pub cycle_end: ParamsCycleEnd<P>,
    /// The cycle's first snapshot (equal to the initial value, version 0).
    pub initial: Box<P>,
}

impl<P: ParamSet> ParamChannel<P> {
    /// A channel with default [`ChannelConfig`], starting at `initial` with version 0.
    pub fn new(initial: P) -> Self {
        Self::with_config(initial, ChannelConfig::default())
    }

    /// A channel with explicit tuning.
    pub fn with_config(initial: P, cfg: ChannelConfig) -> Self {
        let cap = cfg.ring_capacity.max(1);
        let (snap_tx, snap_rx) = rtrb::RingBuffer::new(cap);
        let (ack_tx, ack_rx) = rtrb::RingBuffer::new(cap);
        let (trash_tx, trash_rx) = rtrb::RingBuffer::new(cap * 2);
        let boxed = Box::new(initial.clone());
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                current: initial,
                version: 0,
            }),
            running: AtomicBool::new(false),
        });
        ParamChannel {
            handle: ParamsHandle {
                shared: shared.clone(),
                writer: Arc::new(tokio::sync::Mutex::new(Writer {
                    snap_tx,
                    ack_rx,
                    trash_rx,
                })),
                cfg,
            },
            cycle_end: ParamsCycleEnd {
                shared,
                snap_rx,
                ack_tx,
                trash_tx,
                applied_version: 0,
            },
            initial: boxed,
        }
    }
}

/// The async side: current value and version, and the writer of new snapshots.
pub struct ParamsHandle<P> {
    shared: Arc<Shared<P>>,
    writer: Arc<tokio::sync::Mutex<Writer<P>>>,
    cfg: ChannelConfig,
}

// By hand: no `P: Debug` bound. Takes the state lock briefly, as `version` does.
impl<P> std::fmt::Debug for ParamsHandle<P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParamsHandle")
            .field("version", &self.shared.lock().version)
            .field("running", &self.shared.running.load(Ordering::Relaxed))
            .field("cfg", &self.cfg)
            .finish_non_exhaustive()
    }
}

impl<P> Clone for ParamsHandle<P> {
    fn clone(&self) -> Self {
        Self {
            shared: self.shared.clone(),
            writer: self.writer.clone(),
            cfg: self.cfg,
        }
    }
}

impl<P: ParamSet> ParamsHandle<P> {
    /// A copy of the current value and its version. Not RT-safe (locks, clones).
    pub fn get(&self) -> (P, u64) {
        let st = self.shared.lock();
        (st.current.clone(), st.version)
    }

    /// The current version.
    pub fn version(&self) -> u64 {
        self.shared.lock().version
    }

    /// Whether the cycle is running (between [`ParamsCycleEnd::start`] and `stop`).
    pub fn is_running(&self) -> bool {
        self.shared.running.load(Ordering::Acquire)
    }

    /// Validates `batch` as a whole and hands the new snapshot to the cycle.
    ///
    /// Fails with [`PatchError::Conflict`] if `if_match` is given and differs from the current
    /// version, [`PatchError::Invalid`] listing every bad entry, or [`PatchError::Timeout`] if a
    /// stalled cycle never made room in the ring. On any error nothing changed. Patches are
    /// serialized; a second one waits for the first to be acknowledged.
    ///
    /// Cancel-safe: the new value and version are recorded in the same critical section that
    /// hands the snapshot to the cycle, before the wait for the ack; dropping the future after
    /// that leaves [`ParamsHandle::get`] equal to what the cycle runs (from its next boundary)
    /// and the version is never handed out again. A batch that changes no value returns
    /// [`AppliedAt::Unchanged`] with the current version and sends nothing.
    pub async fn patch(
        &self,
        batch: &serde_json::Map<String, serde_json::Value>,
        if_match: Option<u64>,
    ) -> Result<PatchOutcome, PatchError> {
        let mut w = self.writer.lock().await;
        w.collect_trash();
        // Acks of snapshots whose patch already gave up; nobody waits for them.
        while w.ack_rx.pop().is_ok() {}

        // Validate, and when the cycle runs, hand the snapshot over and record the new value and
        // version in one critical section, before any await: a caller dropped at any await
        // below (client gone) leaves `current`/`version` equal to what the cycle will run, and
        // no version is ever handed out twice.
        let deadline = tokio::time::Instant::now() + self.cfg.ack_timeout;
        let mut pending: Option<Snapshot<P>> = None;
        let (version, changed) = loop {
            {
                let mut st = self.shared.lock();
                if let Some(expected) = if_match {
                    if expected != st.version {
                        return Err(PatchError::Conflict {
                            expected,
                            current: st.version,
                        });
                    }
                }
                let running = self.shared.running.load(Ordering::Acquire);
                // The writer lock is held: nobody else changes `current` meanwhile.
                let new = apply_batch(&st.current, batch, running)?;
                let changed = changed_names(&st.current, &new);
                if changed.is_empty() {
                    return Ok(PatchOutcome {
                        version: st.version,
                        applied: AppliedAt::Unchanged,
                        changed,
                    });
                }
                let version = st.version + 1;
                if !running {
                    st.current = new;
                    st.version = version;
                    return Ok(PatchOutcome {
                        version,
                        applied: AppliedAt::NotRunning,
                        changed,
                    });
                }
                let snap = match pending.take() {
                    Some(mut s) => {
                        s.version = version;
                        *s.value = new.clone();
                        s
                    }
                    None => Snapshot {
                        version,
                        value: Box::new(new.clone()),
                    },
                };
                match w.snap_tx.push(snap) {
                    Ok(()) => {
                        st.current = new;
                        st.version = version;
                        break (version, changed);
                    }
                    Err(rtrb::PushError::Full(s)) => pending = Some(s),
                }
            }
            // The ring is full (stalled cycle): nothing was handed over yet.
            w.collect_trash();
            if tokio::time::Instant::now() >= deadline {
                return Err(PatchError::Timeout(self.cfg.ack_timeout));
            }
            tokio::time::sleep(self.cfg.poll_interval).await;
        };

        loop {
            w.collect_trash();
            if let Some(a) = find_ack(&mut w.ack_rx, version) {
                return Ok(applied_outcome(a, changed));
            }
            if !self.shared.running.load(Ordering::Acquire) {
                // The cycle may have applied it just before stopping; otherwise the queued
                // snapshot is skipped as stale by `start` (which copies `current`).
                if let Some(a) = find_ack(&mut w.ack_rx, version) {
                    return Ok(applied_outcome(a, changed));
                }
                return Ok(PatchOutcome {
                    version,
                    applied: AppliedAt::NotRunning,
                    changed,
                });
            }
            if tokio::time::Instant::now() >= deadline {
                // Queued: the cycle will apply it later; the value is the one in force from now.
                return Ok(PatchOutcome {
                    version,
                    applied: AppliedAt::Pending,
                    changed,
                });
            }
            tokio::time::sleep(self.cfg.poll_interval).await;
        }
    }
}

fn find_ack(rx: &mut rtrb::Consumer<Applied>, version: u64) -> Option<Applied> {
    while let Ok(a) = rx.pop() {
        if a.version == version {
            return Some(a);
        }
    }
    None
}

fn applied_outcome(a: Applied, changed: Vec<&'static str>) -> PatchOutcome {
    PatchOutcome {
        version: a.version,
        applied: AppliedAt::Cycle {
            cycle: a.cycle,
            time_s: a.time_s,
        },
        changed,
    }
}

/// The cycle side. Owned by the cycle thread.
pub struct ParamsCycleEnd<P> {
    shared: Arc<Shared<P>>,
    snap_rx: rtrb::Consumer<Snapshot<P>>,
    ack_tx: rtrb::Producer<Applied>,
    trash_tx: rtrb::Producer<Box<P>>,
    applied_version: u64,
}

// By hand: no `P: Debug` bound; the rings' contents are not shown.
impl<P> std::fmt::Debug for ParamsCycleEnd<P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParamsCycleEnd")
            .field("applied_version", &self.applied_version)
            .finish_non_exhaustive()
    }
}

impl<P: ParamSet> ParamsCycleEnd<P> {
    /// Marks the cycle as running and brings `current` up to date with changes made while it
    /// was stopped. Call it once before entering the timed loop.
    ///
    /// Not RT-safe: it locks the async side's state and may clone `P` and drop the old box.
    pub fn start(&mut self, current: &mut Box<P>) {
        let st = self.shared.lock();
        if st.version > self.applied_version {
            // Reuse the existing allocation.
            current.as_mut().clone_from(&st.current);
            self.applied_version = st.version;
        }
        self.shared.running.store(true, Ordering::Release);
    }

    /// Marks the cycle as stopped: later patches apply at once. RT-safe (one atomic store).
    pub fn stop(&mut self) {
        self.shared.running.store(false, Ordering::Release);
    }

    /// The version of the snapshot the cycle is using.
    pub fn applied_version(&self) -> u64 {
        self.applied_version
    }

    /// At a cycle boundary: swaps in a pending snapshot, if any, and acknowledges it.
    ///
    /// RT-safe: no lock, no allocation, no deallocation (the old box goes back through a ring).
    /// If the return rings are full the swap is deferred to a later boundary. Stale snapshots
    /// (already superseded while the cycle was stopped) are returned unapplied.
    pub fn apply_pending(
        &mut self,
        current: &mut Box<P>,
        cycle: u64,
        time_s: f64,
    ) -> Option<Applied> {
        let mut applied = None;
        while let Ok(next) = self.snap_rx.peek() {
            let stale = next.version <= self.applied_version;
            // Room for the old box (and the ack) must exist before we pop, so nothing is freed here.
            if self.trash_tx.slots() == 0 || (!stale && self.ack_tx.slots() == 0) {
                break;
            }
            let Ok(snap) = self.snap_rx.pop() else { break };
            if stale {
                let _ = self.trash_tx.push(snap.value);
                continue;
            }
            let old = std::mem::replace(current, snap.value);
            let _ = self.trash_tx.push(old);
            self.applied_version = snap.version;
            let a = Applied {
                version: snap.version,
                cycle,
                time_s,
            };
            let _ = self.ack_tx.push(a);
            applied = Some(a);
        }
        applied
    }
}

impl<P> Drop for ParamsCycleEnd<P> {
    fn drop(&mut self) {
        self.shared.running.store(false, Ordering::Release);
    }
}

#[cfg(test)]
mod cancel_tests {
    use super::*;
    use crate::spec::{ParamError, ParamSpec, ParamType, ParamValue};

    static SCHEMA: &[ParamSpec] = &[ParamSpec {
        name: "k",
        ty: ParamType::F64,
        unit: "",
        min: Some(0.0),
        max: Some(1000.0),
        default: ParamValue::F64(1.0),
        description: "a gain",
        writable_while_running: true,
    }];

    #[derive(Debug, Clone, PartialEq)]
    struct One {
        k: f64,
    }

    impl ParamSet for One {
        fn schema() -> &'static [ParamSpec] {
            SCHEMA
        }
        fn get(&self, name: &str) -> Option<ParamValue> {
            (name == "k").then_some(ParamValue::F64(self.k))
        }
        fn set(&mut self, name: &str, v: &ParamValue) -> Result<(), ParamError> {
            match (name, v.as_f64()) {
                ("k", Some(x)) => {
                    self.k = x;
                    Ok(())
                }
                _ => Err(ParamError::UnknownName {
                    name: name.to_owned(),
                }),
            }
        }
    }

    fn batch(k: f64) -> serde_json::Map<String, serde_json::Value> {
        let mut m = serde_json::Map::new();
        m.insert("k".into(), serde_json::json!(k));
        m
    }

    #[tokio::test]
    async fn a_dropped_patch_keeps_its_version_and_value() {
        let ch = ParamChannel::new(One { k: 1.0 });
        let (h, mut end, mut cur) = (ch.handle, ch.cycle_end, ch.initial);
        end.start(&mut cur);
        // The cycle does not run a boundary: the patch waits for the ack and is dropped.
        let r = tokio::time::timeout(Duration::from_millis(20), h.patch(&batch(5.0), None)).await;
        assert!(r.is_err(), "still waiting for the cycle");
        assert_eq!(h.get(), (One { k: 5.0 }, 1), "recorded before the wait");
        let a = end.apply_pending(&mut cur, 10, 0.01).unwrap();
        assert_eq!((a.version, cur.k), (1, 5.0));
        // The next one gets a new version, which the cycle applies (not skipped as stale).
        let r = tokio::time::timeout(Duration::from_millis(20), h.patch(&batch(6.0), None)).await;
        assert!(r.is_err());
        let a = end.apply_pending(&mut cur, 11, 0.011).unwrap();
        assert_eq!((a.version, cur.k), (2, 6.0));
        assert_eq!(h.get(), (One { k: 6.0 }, 2));
        // A no-op: nothing sent, version kept.
        let out = h.patch(&batch(6.0), None).await.unwrap();
        assert_eq!((out.version, out.applied), (2, AppliedAt::Unchanged));
        assert!(end.apply_pending(&mut cur, 12, 0.012).is_none());
        end.stop();
    }
}
