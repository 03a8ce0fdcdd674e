//! Records the field's tools open, written off the cycle thread: MCAP (Foxglove, Lichtblick,
//! PlotJuggler), ASAM MDF 4 (asammdf, CANape), candump `-L` logs and Vector ASC (python-can,
//! can-utils, CANoe / CANalyzer).
//!
//! Two sources feed a [`Recorder`]: the capture's rows (it is a [`rig_capture::RowTap`], run
//! on the capture's writer thread) and the bus's frames, through a [`TappedBus`] around the
//! process's bus whose cycle-side end only pushes `Copy` frames into a lock-free SPSC ring (a
//! full ring drops and counts). Events (drive state changes, parameter changes, stops, EMCY,
//! NMT commands, injected faults) are derived from those two streams on the writer thread.
//! See docs/recording.md for the formats and schemas.

pub mod canlog;
pub mod mcap_out;
pub mod mf4;
pub mod run_mcap;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rig_can::{BusError, CanBus, CanFrame, Outbox, ReceivedFrame};

/// Errors of setting a recording up (writing errors stop one file and are reported, see
/// [`FileReport::error`]).
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A file name whose extension names no format.
    #[error("--record {0}: unknown format (use .mcap, .mf4, .log (candump -L) or .asc)")]
    UnknownFormat(PathBuf),
    /// The file cannot be created.
    #[error("--record {path}: {source}")]
    Create {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// A record's format, from its file name's extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    /// MCAP: signals, frames and events as JSON channels, metadata records; chunked, indexed.
    Mcap,
    /// ASAM MDF 4.10: a signal group with units and a CAN bus-logging group.
    Mf4,
    /// candump `-L` log (frames only).
    Candump,
    /// Vector ASC (frames only).
    Asc,
}

impl Format {
    /// `.mcap`, `.mf4` (or `.mdf`), `.log`, `.asc` (case-insensitive).
    pub fn from_path(path: &Path) -> Result<Self, RecordError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("mcap") => Ok(Self::Mcap),
            Some("mf4") | Some("mdf") => Ok(Self::Mf4),
            Some("log") => Ok(Self::Candump),
            Some("asc") => Ok(Self::Asc),
            _ => Err(RecordError::UnknownFormat(path.to_path_buf())),
        }
    }
}

/// What to record and how to describe it.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// The files (format from each extension).
    pub files: Vec<PathBuf>,
    /// `target` or `plant`: the MCAP topics' prefix (`/target/signals`, ...).
    pub source: String,
    /// The capture's column names (the rows' values in this order).
    pub header: Vec<String>,
    /// Units per column (same order; empty: none, missing: none).
    pub units: Vec<String>,
    /// Run metadata (versions, parameters, seed, bus, mode): MCAP metadata record `run`, the
    /// MF4 file comment.
    pub metadata: BTreeMap<String, String>,
    /// Lockstep: the period (ns); frames are stamped with the SYNCs seen so far times the
    /// period, the capture's own time base. `None` (realtime): the monotonic clock since start.
    pub lockstep_period_ns: Option<u64>,
    /// Interface name in candump logs.
    pub iface: String,
    /// Frames of slack in the ring between the bus and the writer.
    pub frame_capacity: usize,
}

/// One frame as the tap saw it.
#[derive(Debug, Clone, Copy)]
pub struct FrameRecord {
    /// Time (ns) on the capture's time base (see [`RecordOptions::lockstep_period_ns`]).
    pub t_ns: u64,
    /// Sent by this process (else received).
    pub tx: bool,
    /// The frame.
    pub frame: CanFrame,
}

/// The cycle's end of the frame ring.
#[derive(Debug)]
struct FrameTap {
    producer: rtrb::Producer<FrameRecord>,
    dropped: Arc<AtomicU64>,
    unlogged: Arc<AtomicU64>,
    period_ns: Option<u64>,
    syncs: u64,
    t0_ns: u64,
}

impl FrameTap {
    // RT-safe: a vDSO clock read (realtime only) and a ring push.
    fn push(&mut self, frame: &CanFrame, tx: bool) {
        let sync = frame.id() == 0x080 && !frame.is_extended() && !frame.is_remote();
        let t_ns = match self.period_ns {
            Some(p) => {
                if sync {
                    self.syncs += 1;
                }
                self.syncs.saturating_mul(p)
            }
            None => rig_can::monotonic_ns().saturating_sub(self.t0_ns),
        };
        let rec = FrameRecord {
            t_ns,
            tx,
            frame: *frame,
        };
        if self.producer.push(rec).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// A bus whose traffic is also handed to a recorder. Without a tap it is the bus itself (one
/// branch per frame). RT-safe as the bus it wraps: a frame costs one ring push, never a wait
/// or an allocation (the `tap_costs_no_allocation` test).
#[derive(Debug)]
pub struct TappedBus<B> {
    inner: B,
    tap: Option<FrameTap>,
}

impl<B: CanBus> TappedBus<B> {
    /// `bus` without a recording.
    pub fn plain(bus: B) -> Self {
        Self {
            inner: bus,
            tap: None,
        }
    }
    /// The bus inside.
    pub fn inner(&self) -> &B {
        &self.inner
    }
}

impl<B: CanBus> CanBus for TappedBus<B> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let r = self.inner.send(frame);
        if r.is_ok() {
            if let Some(t) = self.tap.as_mut() {
                t.push(frame, true);
            }
        }
        r
    }
    fn send_outbox(&mut self, out: &Outbox) -> u64 {
        let failed = self.inner.send_outbox(out);
        if let Some(t) = self.tap.as_mut() {
            if failed == 0 {
                for f in out.iter() {
                    t.push(f, true);
                }
            } else {
                // Which ones failed is unknown: none is logged, all are counted.
                t.unlogged.fetch_add(out.len() as u64, Ordering::Relaxed);
            }
        }
        failed
    }
    fn try_recv(&mut self) -> Result<Option<ReceivedFrame>, BusError> {
        let r = self.inner.try_recv();
        if let (Ok(Some(rx)), Some(t)) = (&r, self.tap.as_mut()) {
            t.push(&rx.frame, false);
        }
        r
    }
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, BusError> {
        let r = self.inner.recv_timeout(timeout);
        if let (Ok(Some(rx)), Some(t)) = (&r, self.tap.as_mut()) {
            t.push(&rx.frame, false);
        }
        r
    }
    fn set_busy_poll(&mut self, spin: Duration) {
        self.inner.set_busy_poll(spin)
    }
    fn stats(&self) -> rig_can::BusStats {
        self.inner.stats()
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
}

/// What one record file got.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct FileReport {
    /// The file.
    pub path: PathBuf,
    /// Its format.
    pub format: Option<Format>,
    /// Signal rows written.
    pub rows: u64,
    /// Frames written.
    pub frames: u64,
    /// Events written (MCAP).
    pub events: u64,
    /// The write error that stopped this file (the run went on), if any.
    pub error: Option<String>,
}

/// `PATH (N rows, N frames, N events[; stopped: ERROR])`, as both processes print it.
impl std::fmt::Display for FileReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} ({} rows, {} frames, {} events",
            self.path.display(),
            self.rows,
            self.frames,
            self.events
        )?;
        if let Some(e) = &self.error {
            write!(f, "; stopped: {e}")?;
        }
        f.write_str(")")
    }
}

impl RecordReport {
    /// `N rows, N frames, N unlogged sent frames`: what the recording lost.
    pub fn losses(&self) -> String {
        format!(
            "{} rows, {} frames, {} unlogged sent frames",
            self.dropped_rows, self.dropped_frames, self.unlogged_tx_frames
        )
    }
}

/// What a recording wrote and lost.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RecordReport {
    /// Per file.
    pub files: Vec<FileReport>,
    /// Capture rows lost to a full ring (they are in no record, nor in the CSV).
    pub dropped_rows: u64,
    /// Frames lost to a full frame ring.
    pub dropped_frames: u64,
    /// Frames sent in a batch of which the bus refused some: not logged (which ones went out
    /// is unknown).
    pub unlogged_tx_frames: u64,
}

/// Reads the recording's report once the capture writer has finished.
#[derive(Debug, Clone)]
pub struct RecordHandle(Arc<Mutex<Option<RecordReport>>>);

impl RecordHandle {
    /// The report, once the capture writer finished (`CaptureWriter::finish` returned).
    pub fn report(&self) -> Option<RecordReport> {
        self.0.lock().ok().and_then(|g| g.clone())
    }
}

/// One derived event.
#[derive(Debug, Clone)]
pub struct Event {
    /// Time (s, capture time base).
    pub t_s: f64,
    /// `drive_state`, `params`, `running`, `fault`, `emcy`, `nmt`.
    pub kind: &'static str,
    /// Human-readable text.
    pub message: String,
    /// foxglove.Log level: 2 info, 3 warning, 4 error.
    pub level: u8,
}

/// A file being written.
enum Output {
    Mcap(Box<mcap_out::McapOut>),
    Mf4(Box<mf4::Mf4Writer<BufWriter<File>>>),
    Candump(BufWriter<File>, String),
    Asc(BufWriter<File>, String),
}

struct OpenFile {
    out: Option<Output>,
    report: FileReport,
}

/// The writer-thread side: a [`rig_capture::RowTap`] that also drains the frame ring.
pub struct Recorder {
    files: Vec<OpenFile>,
    frames: rtrb::Consumer<FrameRecord>,
    dropped_frames: Arc<AtomicU64>,
    unlogged: Arc<AtomicU64>,
    header: Vec<String>,
    t_index: Option<usize>,
    watch: Vec<Watch>,
    last: Vec<f64>,
    start_unix_ns: u64,
    iface: String,
    done: RecordHandle,
    last_flush: Instant,
    events: Vec<Event>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("files", &self.files.len())
            .finish()
    }
}

/// Which columns raise events when they change.
#[derive(Debug, Clone, Copy)]
enum Watch {
    None,
    Statusword,
    Params,
    Running,
    Faults,
}

/// The tap for the bus, the tap for the capture, and the handle for the report.
pub struct Recording {
    /// Hand to `rig_capture::start_with_taps`.
    pub tap: Box<dyn rig_capture::RowTap>,
    /// Wrap the process's bus with this ([`Recording::tap_bus`]).
    frame_tap: Option<FrameTap>,
    /// Read the report after the capture finished.
    pub handle: RecordHandle,
}

impl std::fmt::Debug for Recording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recording").finish_non_exhaustive()
    }
}

impl Recording {
    /// `bus` with its traffic handed to this recording (call once; later calls wrap without a
    /// tap).
    pub fn tap_bus<B: CanBus>(&mut self, bus: B) -> TappedBus<B> {
        TappedBus {
            inner: bus,
            tap: self.frame_tap.take(),
        }
    }
}

/// Creates every file and the taps. Not RT-safe (creates files, allocates).
pub fn start(opts: &RecordOptions) -> Result<Recording, RecordError> {
    let start_unix_ns = rig_can::realtime_ns();
    let t_index = opts.header.iter().position(|h| h == "t_s");
    let mut files = Vec::with_capacity(opts.files.len());
    for path in &opts.files {
        let format = Format::from_path(path)?;
        let create = |p: &Path| {
            File::create(p).map_err(|source| RecordError::Create {
                path: p.to_path_buf(),
                source,
            })
        };
        let file = create(path)?;
        let io_err = |source| RecordError::Create {
            path: path.clone(),
            source,
        };
        let out = match format {
            Format::Mcap => Output::Mcap(Box::new(
                mcap_out::McapOut::new(BufWriter::new(file), opts, start_unix_ns)
                    .map_err(|e| io_err(std::io::Error::other(e.to_string())))?,
            )),
            Format::Mf4 => {
                let signals = opts
                    .header
                    .iter()
                    .enumerate()
                    .map(|(i, name)| mf4::Mf4Signal {
                        name: name.clone(),
                        unit: opts.units.get(i).cloned().unwrap_or_default(),
                    })
                    .collect();
                let comment = opts
                    .metadata
                    .iter()
                    .map(|(k, v)| format!("{k}: {v}"))
                    .collect::<Vec<_>>()
                    .join("\n");
                Output::Mf4(Box::new(
                    mf4::Mf4Writer::new(
                        BufWriter::with_capacity(1 << 16, file),
                        signals,
                        t_index,
                        start_unix_ns,
                        comment,
                    )
                    .map_err(io_err)?,
                ))
            }
            Format::Candump => Output::Candump(BufWriter::new(file), String::new()),
            Format::Asc => {
                let mut s = String::new();
                canlog::asc_header(&mut s, &canlog::asc_date(start_unix_ns));
                let mut w = BufWriter::new(file);
                w.write_all(s.as_bytes()).map_err(io_err)?;
                Output::Asc(w, String::new())
            }
        };
        files.push(OpenFile {
            out: Some(out),
            report: FileReport {
                path: path.clone(),
                format: Some(format),
                ..FileReport::default()
            },
        });
    }
    let (producer, consumer) = rtrb::RingBuffer::new(opts.frame_capacity.max(64));
    let dropped = Arc::new(AtomicU64::new(0));
    let unlogged = Arc::new(AtomicU64::new(0));
    let watch = watch_of(&opts.header);
    let done = RecordHandle(Arc::new(Mutex::new(None)));
    let rec = Recorder {
        files,
        frames: consumer,
        dropped_frames: dropped.clone(),
        unlogged: unlogged.clone(),
        header: opts.header.clone(),
        t_index,
        watch,
        last: Vec::new(),
        start_unix_ns,
        iface: opts.iface.clone(),
        done: done.clone(),
        last_flush: Instant::now(),
        events: Vec::new(),
    };
    Ok(Recording {
        tap: Box::new(rec),
        frame_tap: Some(FrameTap {
            producer,
            dropped,
            unlogged,
            period_ns: opts.lockstep_period_ns,
            syncs: 0,
            t0_ns: rig_can::monotonic_ns(),
        }),
        handle: done,
    })
}

/// Which columns raise events when they change (by name, as both processes name them).
fn watch_of(header: &[String]) -> Vec<Watch> {
    header
        .iter()
        .map(|h| {
            if h.ends_with(".statusword") {
                Watch::Statusword
            } else if h == "params_version" {
                Watch::Params
            } else if h == "running" {
                Watch::Running
            } else if h == "faults" {
                Watch::Faults
            } else {
                Watch::None
            }
        })
        .collect()
}

/// The CiA 402 state a statusword shows.
pub fn cia402_state(sw: u16) -> &'static str {
    if sw & 0x4F == 0x00 {
        "NOT READY TO SWITCH ON"
    } else if sw & 0x4F == 0x40 {
        "SWITCH ON DISABLED"
    } else if sw & 0x6F == 0x21 {
        "READY TO SWITCH ON"
    } else if sw & 0x6F == 0x23 {
        "SWITCHED ON"
    } else if sw & 0x6F == 0x27 {
        "OPERATION ENABLED"
    } else if sw & 0x6F == 0x07 {
        "QUICK STOP ACTIVE"
    } else if sw & 0x4F == 0x0F {
        "FAULT REACTION ACTIVE"
    } else if sw & 0x4F == 0x08 {
        "FAULT"
    } else {
        "UNKNOWN"
    }
}

/// Events a row raises against the previous one (`last` empty: the first row, which raises
/// the drives' initial states only).
fn row_events(
    header: &[String],
    watch: &[Watch],
    last: &[f64],
    row: &[f64],
    t_s: f64,
    out: &mut Vec<Event>,
) {
    for (i, v) in row.iter().enumerate() {
        let w = watch.get(i).copied().unwrap_or(Watch::None);
        let prev = last.get(i).copied();
        let name = header.get(i).map(String::as_str).unwrap_or("?");
        match w {
            Watch::None => {}
            Watch::Statusword => {
                let now = cia402_state(*v as u16);
                let before = prev.map(|p| cia402_state(p as u16));
                if before != Some(now) {
                    let axis = name.trim_end_matches(".statusword");
                    let level = match now {
                        "FAULT" | "FAULT REACTION ACTIVE" => 4,
                        "QUICK STOP ACTIVE" => 3,
                        _ => 2,
                    };
                    out.push(Event {
                        t_s,
                        kind: "drive_state",
                        message: match before {
                            Some(b) => {
                                format!("{axis}: {b} -> {now} (statusword 0x{:04X})", *v as u16)
                            }
                            None => format!("{axis}: {now} (statusword 0x{:04X})", *v as u16),
                        },
                        level,
                    });
                }
            }
            _ => {
                let Some(p) = prev else { continue };
                if p == *v || (p.is_nan() && v.is_nan()) {
                    continue;
                }
                let (kind, message, level) = match w {
                    Watch::Params => ("params", format!("parameters version {p} -> {v}"), 2),
                    Watch::Running if *v == 0.0 => ("running", "stopped running".to_string(), 3),
                    Watch::Running => ("running", "running".to_string(), 2),
                    _ => (
                        "fault",
                        format!("injected faults 0x{:X} -> 0x{:X}", p as u64, *v as u64),
                        if *v == 0.0 { 2 } else { 3 },
                    ),
                };
                out.push(Event {
                    t_s,
                    kind,
                    message,
                    level,
                });
            }
        }
    }
}

/// The event a frame raises: an EMCY (0x081..0x0FF, 8 bytes) or an NMT command (0x000).
pub fn frame_event(t_s: f64, f: &CanFrame) -> Option<Event> {
    if f.is_extended() || f.is_remote() || f.is_error() {
        return None;
    }
    let d = f.data();
    match f.id() {
        0x000 if d.len() == 2 => {
            let cmd = match d[0] {
                0x01 => "start",
                0x02 => "stop",
                0x80 => "pre-operational",
                0x81 => "reset node",
                0x82 => "reset communication",
                _ => "unknown",
            };
            Some(Event {
                t_s,
                kind: "nmt",
                message: format!("NMT {cmd} (0x{:02X}) node {}", d[0], d[1]),
                level: 2,
            })
        }
        id @ 0x081..=0x0FF if d.len() == 8 => {
            let code = u16::from_le_bytes([d[0], d[1]]);
            Some(Event {
                t_s,
                kind: "emcy",
                message: format!(
                    "EMCY node {}: code 0x{code:04X}, error register 0x{:02X}",
                    id - 0x80,
                    d[2]
                ),
                level: if code == 0 { 2 } else { 4 },
            })
        }
        _ => None,
    }
}

impl Recorder {
    fn fail(f: &mut OpenFile, e: impl std::fmt::Display) {
        let msg = format!("{}: {e}; recording to it stopped", f.report.path.display());
        // Off the cycle thread: a message is allowed here.
        eprintln!("rig-record: {msg}");
        f.report.error = Some(msg);
        f.out = None;
    }

    fn drain_frames(&mut self) {
        while let Ok(fr) = self.frames.pop() {
            let t_s = fr.t_ns as f64 * 1e-9;
            if let Some(ev) = frame_event(t_s, &fr.frame) {
                self.events.push(ev);
            }
            for f in self.files.iter_mut() {
                let r = match f.out.as_mut() {
                    None => continue,
                    Some(Output::Mcap(m)) => m.frame(&fr).map_err(|e| e.to_string()),
                    Some(Output::Mf4(m)) => {
                        m.frame(t_s, &fr.frame, fr.tx).map_err(|e| e.to_string())
                    }
                    Some(Output::Candump(w, line)) => {
                        line.clear();
                        let unix = (self.start_unix_ns + fr.t_ns) as f64 * 1e-9;
                        canlog::candump_line(line, unix, &self.iface, &fr.frame, fr.tx);
                        w.write_all(line.as_bytes()).map_err(|e| e.to_string())
                    }
                    Some(Output::Asc(w, line)) => {
                        line.clear();
                        canlog::asc_line(line, t_s, &fr.frame, fr.tx);
                        w.write_all(line.as_bytes()).map_err(|e| e.to_string())
                    }
                };
                match r {
                    Ok(()) => f.report.frames += 1,
                    Err(e) => Self::fail(f, e),
                }
            }
            self.flush_events();
        }
    }

    fn flush_events(&mut self) {
        if self.events.is_empty() {
            return;
        }
        for f in self.files.iter_mut() {
            if let Some(Output::Mcap(m)) = f.out.as_mut() {
                for ev in &self.events {
                    match m.event(ev) {
                        Ok(()) => f.report.events += 1,
                        Err(e) => {
                            Self::fail(f, e);
                            break;
                        }
                    }
                }
            }
        }
        self.events.clear();
    }

    /// Every second: the MCAP's open chunk and every buffer to the file, so that a killed
    /// run leaves all but the last second readable.
    fn periodic_flush(&mut self, force: bool) {
        if !force && self.last_flush.elapsed() < Duration::from_secs(1) {
            return;
        }
        self.last_flush = Instant::now();
        for f in self.files.iter_mut() {
            let r = match f.out.as_mut() {
                None => continue,
                Some(Output::Mcap(m)) => m.flush().map_err(|e| e.to_string()),
                Some(Output::Mf4(m)) => m.flush().map_err(|e| e.to_string()),
                Some(Output::Candump(w, _)) | Some(Output::Asc(w, _)) => {
                    w.flush().map_err(|e| e.to_string())
                }
            };
            if let Err(e) = r {
                Self::fail(f, e);
            }
        }
    }
}

impl rig_capture::RowTap for Recorder {
    fn row(&mut self, values: &[f64]) {
        // Frames up to now first, so that files interleave in time order as far as possible.
        self.drain_frames();
        let t_s = self
            .t_index
            .and_then(|i| values.get(i).copied())
            .unwrap_or(0.0);
        row_events(
            &self.header,
            &self.watch,
            &self.last,
            values,
            t_s,
            &mut self.events,
        );
        self.last.clear();
        self.last.extend_from_slice(values);
        for f in self.files.iter_mut() {
            let r = match f.out.as_mut() {
                Some(Output::Mcap(m)) => m.signals(values, t_s).map_err(|e| e.to_string()),
                Some(Output::Mf4(m)) => m.signals(values).map_err(|e| e.to_string()),
                _ => continue,
            };
            match r {
                Ok(()) => f.report.rows += 1,
                Err(e) => Self::fail(f, e),
            }
        }
        self.flush_events();
        self.periodic_flush(false);
    }

    fn idle(&mut self) {
        self.drain_frames();
        self.periodic_flush(false);
    }

    fn finish(&mut self, dropped_rows: u64) {
        self.drain_frames();
        let report_base = RecordReport {
            files: Vec::new(),
            dropped_rows,
            dropped_frames: self.dropped_frames.load(Ordering::Relaxed),
            unlogged_tx_frames: self.unlogged.load(Ordering::Relaxed),
        };
        let mut files = Vec::new();
        for mut f in std::mem::take(&mut self.files) {
            let r = match f.out.take() {
                None => Ok(()),
                Some(Output::Mcap(m)) => {
                    m.finish(&report_base, &f.report).map_err(|e| e.to_string())
                }
                Some(Output::Mf4(m)) => m.finish().map(|_| ()).map_err(|e| e.to_string()),
                Some(Output::Candump(mut w, _)) => w.flush().map_err(|e| e.to_string()),
                Some(Output::Asc(mut w, mut line)) => {
                    line.clear();
                    canlog::asc_footer(&mut line);
                    w.write_all(line.as_bytes())
                        .and_then(|()| w.flush())
                        .map_err(|e| e.to_string())
                }
            };
            if let Err(e) = r {
                Self::fail(&mut f, e);
            }
            files.push(f.report);
        }
        if let Ok(mut g) = self.done.0.lock() {
            *g = Some(RecordReport {
                files,
                ..report_base
            });
        }
    }
}

/// A process's capture and recording together: what both runners start with a few lines.
#[derive(Debug)]
pub struct Capture {
    /// Hand to the cycle (it pushes rows); `None` without CSV and record.
    pub sink: Option<rig_capture::CaptureSink>,
    writer: Option<rig_capture::CaptureWriter>,
    frame_tap: Option<FrameTap>,
    handle: Option<RecordHandle>,
    csv: bool,
}

/// [`Capture::finish`]'s result.
#[derive(Debug, Default)]
pub struct CaptureResult {
    /// The CSV's summary (`None` without a CSV).
    pub csv: Option<rig_capture::CaptureSummary>,
    /// The recording's report (`None` without `--record`).
    pub record: Option<RecordReport>,
}

/// Starts the capture writer with the CSV (`csv`) and/or the record files (`record`, whose
/// `header` is used for both); neither: nothing runs.
pub fn start_capture(
    csv: Option<&Path>,
    record: &RecordOptions,
    capacity: usize,
) -> std::io::Result<Capture> {
    if csv.is_none() && record.files.is_empty() {
        return Ok(Capture {
            sink: None,
            writer: None,
            frame_tap: None,
            handle: None,
            csv: false,
        });
    }
    let (taps, frame_tap, handle) = if record.files.is_empty() {
        (Vec::new(), None, None)
    } else {
        let mut r = start(record).map_err(std::io::Error::other)?;
        let ft = r.frame_tap.take();
        (vec![r.tap], ft, Some(r.handle))
    };
    let (sink, writer) = rig_capture::start_with_taps(csv, &record.header, capacity, taps)?;
    Ok(Capture {
        sink: Some(sink),
        writer: Some(writer),
        frame_tap,
        handle,
        csv: csv.is_some(),
    })
}

impl Capture {
    /// `bus` with its frames recorded (when recording; once).
    pub fn tap_bus<B: CanBus>(&mut self, bus: B) -> TappedBus<B> {
        TappedBus {
            inner: bus,
            tap: self.frame_tap.take(),
        }
    }
    /// Drains and closes everything (after the cycle released the sink).
    pub fn finish(self) -> std::io::Result<CaptureResult> {
        let summary = match self.writer {
            Some(w) => Some(w.finish()?),
            None => None,
        };
        Ok(CaptureResult {
            csv: summary.filter(|_| self.csv),
            record: self.handle.and_then(|h| h.report()),
        })
    }
}

/// The units of columns named as the processes name them: `<axis>.<signal>` looked up in
/// `table` (signal, unit), `t_s` in seconds; others none.
pub fn units_for(header: &[String], table: &[(&str, &str)]) -> Vec<String> {
    header
        .iter()
        .map(|h| {
            if h == "t_s" {
                return "s".to_string();
            }
            let sig = h.split_once('.').map(|(_, s)| s).unwrap_or(h);
            table
                .iter()
                .find(|(n, _)| *n == sig)
                .map(|(_, u)| (*u).to_string())
                .unwrap_or_default()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_from_extensions() {
        assert_eq!(
            Format::from_path(Path::new("a.MCAP")).unwrap(),
            Format::Mcap
        );
        assert_eq!(Format::from_path(Path::new("a.mf4")).unwrap(), Format::Mf4);
        assert_eq!(
            Format::from_path(Path::new("a.log")).unwrap(),
            Format::Candump
        );
        assert_eq!(Format::from_path(Path::new("a.asc")).unwrap(), Format::Asc);
        assert!(Format::from_path(Path::new("a.csv")).is_err());
        assert!(Format::from_path(Path::new("a")).is_err());
    }

    #[test]
    fn drive_states_and_changes_raise_events() {
        let header: Vec<String> = ["t_s", "x.statusword", "params_version", "running"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let watch = vec![
            Watch::None,
            Watch::Statusword,
            Watch::Params,
            Watch::Running,
        ];
        let mut ev = Vec::new();
        row_events(
            &header,
            &watch,
            &[],
            &[0.0, 0x0250 as f64, 1.0, 0.0],
            0.0,
            &mut ev,
        );
        assert_eq!(ev.len(), 1);
        assert_eq!(ev[0].message, "x: SWITCH ON DISABLED (statusword 0x0250)");
        let last = [0.0, 0x0250 as f64, 1.0, 0.0];
        ev.clear();
        // Same state, other bits (target reached): no event.
        row_events(
            &header,
            &watch,
            &last,
            &[0.001, 0x0650 as f64, 1.0, 0.0],
            0.001,
            &mut ev,
        );
        assert!(ev.is_empty());
        row_events(
            &header,
            &watch,
            &last,
            &[0.002, 0x0237 as f64, 2.0, 1.0],
            0.002,
            &mut ev,
        );
        let kinds: Vec<&str> = ev.iter().map(|e| e.kind).collect();
        assert_eq!(kinds, ["drive_state", "params", "running"]);
        assert!(ev[0]
            .message
            .contains("SWITCH ON DISABLED -> OPERATION ENABLED"));
    }

    #[test]
    fn emcy_and_nmt_frames_raise_events() {
        let e = CanFrame::new(0x081, &[0x10, 0x81, 0x11, 0, 0, 0, 0, 0]).unwrap();
        let ev = frame_event(1.0, &e).unwrap();
        assert_eq!(ev.kind, "emcy");
        assert!(ev.message.contains("node 1: code 0x8110"));
        assert_eq!(ev.level, 4);
        let n = CanFrame::new(0x000, &[0x01, 0x00]).unwrap();
        assert_eq!(frame_event(0.0, &n).unwrap().kind, "nmt");
        // A TPDO is no event; neither is SYNC (0x080, no data).
        assert!(frame_event(0.0, &CanFrame::new(0x181, &[0; 8]).unwrap()).is_none());
        assert!(frame_event(0.0, &CanFrame::new(0x080, &[]).unwrap()).is_none());
    }

    #[test]
    fn cia402_states() {
        assert_eq!(cia402_state(0x0237), "OPERATION ENABLED");
        assert_eq!(cia402_state(0x0217), "QUICK STOP ACTIVE");
        assert_eq!(cia402_state(0x0218), "FAULT");
        assert_eq!(cia402_state(0x0231), "READY TO SWITCH ON");
    }
}
