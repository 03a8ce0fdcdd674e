//! Per-cycle capture to CSV for both processes. The cycle pushes fixed-size records into an
//! SPSC ring (`rtrb`); a writer thread drains it into a buffered file. A full ring drops the
//! record and counts it. [`CaptureSink::request_flush`] asks the writer to put every row
//! pushed so far on disk (a process about to be killed on purpose); the cycle side only
//! touches atomics.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// Most values one record can hold (2 axes of 23 signals, 10 run columns and controller
/// signals fit).
pub const MAX_SIGNALS: usize = 96;

/// One row: `len` values, the first being the cycle index. Fixed size so the ring never
/// allocates per row.
#[derive(Clone, Copy)]
pub struct Record {
    len: u8,
    values: [f64; MAX_SIGNALS],
}

impl Record {
    /// A record from a slice (values past [`MAX_SIGNALS`] are dropped). RT-safe.
    pub fn from_slice(values: &[f64]) -> Self {
        let n = values.len().min(MAX_SIGNALS);
        let mut v = [0.0; MAX_SIGNALS];
        v[..n].copy_from_slice(&values[..n]);
        Self {
            len: n as u8,
            values: v,
        }
    }
    /// The row's values, cycle index first (only the `len` that were pushed).
    pub fn values(&self) -> &[f64] {
        &self.values[..usize::from(self.len)]
    }
}

// Only the used values: the unused tail of the array is zeros.
impl std::fmt::Debug for Record {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_tuple("Record").field(&self.values()).finish()
    }
}

/// Flush requests from the cycle and the writer's acknowledgements: counters, so that the
/// cycle never blocks and a request is never lost.
#[derive(Debug, Default)]
struct FlushState {
    /// Requests made (the last ticket handed out).
    requested: AtomicU64,
    /// The last request the writer completed; `u64::MAX` once the writer thread has ended
    /// (nothing more will be written: waiting on it is pointless).
    done: AtomicU64,
}

/// A flush request's number ([`CaptureSink::request_flush`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct FlushTicket(u64);

/// The cycle's end of a capture.
#[derive(Debug)]
pub struct CaptureSink {
    producer: rtrb::Producer<Record>,
    dropped: Arc<AtomicU64>,
    flush: Arc<FlushState>,
}

impl CaptureSink {
    /// Queues one row. RT-safe: never blocks or allocates; a full ring counts a drop.
    pub fn push(&mut self, values: &[f64]) {
        if self.producer.push(Record::from_slice(values)).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Asks the writer thread to write every row pushed so far to the file and flush it (and
    /// its taps, [`RowTap::flush`]); [`CaptureSink::flushed`] tells when it did. RT-safe: one
    /// atomic add, no waiting.
    pub fn request_flush(&self) -> FlushTicket {
        // AcqRel: the rows pushed before this are visible to the writer that reads the
        // request (rtrb publishes each push with release).
        FlushTicket(self.flush.requested.fetch_add(1, Ordering::AcqRel) + 1)
    }

    /// True once the writer completed `ticket` (the rows pushed before it are in the file, as
    /// far as the OS is concerned: a SIGKILL then loses none), or once the writer has ended.
    /// RT-safe.
    pub fn flushed(&self, ticket: FlushTicket) -> bool {
        self.flush.done.load(Ordering::Acquire) >= ticket.0
    }
}

// Marks the writer as ended however its thread leaves (an I/O error included), so that no
// one waits for a flush that will never come.
struct WriterEnded(Arc<FlushState>);

impl Drop for WriterEnded {
    fn drop(&mut self) {
        self.0.done.store(u64::MAX, Ordering::Release);
    }
}

/// The writer thread and its result.
#[derive(Debug)]
pub struct CaptureWriter {
    handle: Option<JoinHandle<std::io::Result<u64>>>,
    stop: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    path: PathBuf,
}

/// What a finished capture wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CaptureSummary {
    /// The CSV file written.
    pub path: PathBuf,
    /// Data rows written (the header not counted).
    pub rows: u64,
    /// Rows the cycle dropped because the ring was full.
    pub dropped: u64,
}

/// A consumer of the capture's rows besides the CSV (a recorder), run on the writer thread:
/// it may allocate, block and do I/O; the cycle never waits for it.
pub trait RowTap: Send {
    /// One row, in the order the cycle pushed them (cycle index first).
    fn row(&mut self, values: &[f64]);
    /// Called when the ring is empty (about every 2 ms while idle): drain other sources, flush.
    fn idle(&mut self) {}
    /// A flush was requested ([`CaptureSink::request_flush`]): write out what was received.
    /// By default what [`RowTap::idle`] does.
    fn flush(&mut self) {
        self.idle();
    }
    /// The capture ended; `dropped` rows were lost to a full ring over the whole run.
    fn finish(&mut self, dropped: u64);
}

/// Opens `path`, writes the header and starts the writer thread. `capacity` rows of slack.
pub fn start(
    path: &Path,
    header: &[String],
    capacity: usize,
) -> std::io::Result<(CaptureSink, CaptureWriter)> {
    start_with_taps(Some(path), header, capacity, Vec::new())
}

/// [`start`] with extra consumers of every row (`taps`), and the CSV optional (`csv` `None`:
/// rows go to the taps only; the summary's `path` is then empty).
pub fn start_with_taps(
    csv: Option<&Path>,
    header: &[String],
    capacity: usize,
    mut taps: Vec<Box<dyn RowTap>>,
) -> std::io::Result<(CaptureSink, CaptureWriter)> {
    let mut out = match csv {
        Some(path) => {
            let file = File::create(path)?;
            let mut out = BufWriter::with_capacity(1 << 16, file);
            writeln!(out, "{}", header.join(","))?;
            Some(out)
        }
        None => None,
    };
    let (producer, mut consumer) = rtrb::RingBuffer::<Record>::new(capacity.max(16));
    let stop = Arc::new(AtomicBool::new(false));
    let dropped = Arc::new(AtomicU64::new(0));
    let stop_w = stop.clone();
    let dropped_w = dropped.clone();
    let flush = Arc::new(FlushState::default());
    let flush_w = flush.clone();
    let handle = std::thread::Builder::new()
        .name("capture-writer".into())
        .spawn(move || -> std::io::Result<u64> {
            let ended = WriterEnded(flush_w);
            let flush = &ended.0;
            let mut flushed = 0u64;
            let mut rows = 0u64;
            let mut line = String::with_capacity(1024);
            loop {
                let stopping = stop_w.load(Ordering::Acquire);
                // Read before draining: every row pushed before this request is then popped
                // below.
                let wanted = flush.requested.load(Ordering::Acquire);
                let mut any = false;
                while let Ok(rec) = consumer.pop() {
                    any = true;
                    if let Some(out) = out.as_mut() {
                        line.clear();
                        for (i, v) in rec.values().iter().enumerate() {
                            if i > 0 {
                                line.push(',');
                            }
                            format_value(&mut line, *v);
                        }
                        line.push('\n');
                        out.write_all(line.as_bytes())?;
                    }
                    for t in taps.iter_mut() {
                        t.row(rec.values());
                    }
                    rows += 1;
                }
                if wanted > flushed {
                    if let Some(out) = out.as_mut() {
                        out.flush()?;
                    }
                    for t in taps.iter_mut() {
                        t.flush();
                    }
                    flushed = wanted;
                    flush.done.store(wanted, Ordering::Release);
                }
                if !any {
                    for t in taps.iter_mut() {
                        t.idle();
                    }
                }
                if stopping && !any {
                    break;
                }
                if !any {
                    std::thread::sleep(Duration::from_millis(2));
                }
            }
            for t in taps.iter_mut() {
                t.finish(dropped_w.load(Ordering::Relaxed));
            }
            if let Some(out) = out.as_mut() {
                out.flush()?;
            }
            Ok(rows)
        })?;
    Ok((
        CaptureSink {
            producer,
            dropped: dropped.clone(),
            flush,
        },
        CaptureWriter {
            handle: Some(handle),
            stop,
            dropped,
            path: csv.map(Path::to_path_buf).unwrap_or_default(),
        },
    ))
}

/// Integers print without a fraction; others with enough digits to round-trip.
fn format_value(line: &mut String, v: f64) {
    use std::fmt::Write as _;
    if v.fract() == 0.0 && v.abs() < 1e15 {
        let _ = write!(line, "{}", v as i64);
    } else {
        let _ = write!(line, "{v}");
    }
}

impl CaptureWriter {
    /// Drains what is left, closes the file and reports.
    pub fn finish(mut self) -> std::io::Result<CaptureSummary> {
        self.stop.store(true, Ordering::Release);
        let rows = match self.handle.take() {
            Some(h) => h
                .join()
                .map_err(|_| std::io::Error::other("capture writer panicked"))??,
            None => 0,
        };
        Ok(CaptureSummary {
            path: self.path.clone(),
            rows,
            dropped: self.dropped.load(Ordering::Relaxed),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_reach_the_file_in_order() {
        let dir = std::env::temp_dir().join(format!("capture-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("c.csv");
        let (mut sink, writer) = start(&path, &["cycle".into(), "x".into()], 64).unwrap();
        for k in 0..1000 {
            sink.push(&[k as f64, k as f64 * 0.5]);
            if k % 50 == 0 {
                std::thread::sleep(Duration::from_millis(3));
            }
        }
        let s = writer.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "cycle,x");
        assert_eq!(s.rows + s.dropped, 1000);
        assert_eq!(lines.len() as u64, s.rows + 1);
        assert_eq!(lines[1], "0,0");
        assert_eq!(lines[2], "1,0.5");
    }

    #[test]
    fn a_flush_puts_every_row_pushed_before_it_in_the_file() {
        let dir = std::env::temp_dir().join(format!("capture-flush-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("c.csv");
        let (mut sink, writer) = start(&path, &["cycle".into()], 4096).unwrap();
        for round in 0..5u64 {
            for k in 0..300 {
                sink.push(&[(round * 300 + k) as f64]);
            }
            let ticket = sink.request_flush();
            let t0 = std::time::Instant::now();
            while !sink.flushed(ticket) {
                assert!(t0.elapsed() < Duration::from_secs(30), "no flush");
                std::thread::sleep(Duration::from_micros(200));
            }
            // The writer is still running: the rows are in the file only through the flush.
            let text = std::fs::read_to_string(&path).unwrap();
            let n = text.lines().count() as u64 - 1;
            assert_eq!(n, (round + 1) * 300, "round {round}");
            assert!(text.ends_with(&format!("\n{}\n", (round + 1) * 300 - 1)));
        }
        let s = writer.finish().unwrap();
        assert_eq!((s.rows, s.dropped), (1500, 0));
    }

    #[test]
    fn a_flush_is_never_waited_for_once_the_writer_ended() {
        let dir = std::env::temp_dir().join(format!("capture-ended-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (sink, writer) = start(&dir.join("c.csv"), &["cycle".into()], 64).unwrap();
        writer.finish().unwrap();
        assert!(sink.flushed(sink.request_flush()));
    }
}
