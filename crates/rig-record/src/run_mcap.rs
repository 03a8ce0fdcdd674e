//! A finished run's MCAP, written after the run from the records it already holds parsed
//! ([`write_run_mcap_tables`]: the columns the run's analysis reads; `target-rt test`,
//! experiments and sweeps: `capture.mcap` beside `capture.csv` / `truth.csv`), or from CSV
//! text ([`write_run_mcap`]). Nothing of it runs while the cycle does.
//!
//! One file holds every source, so that Foxglove / PlotJuggler show the controller's estimate
//! and the plant's truth on one time axis: per source `/<source>/signals` (`rig.Signals`, the
//! same schema, nesting and unit metadata as a `--record` MCAP) and `/<source>/events`
//! (`foxglove.Log`: drive state, parameter, running and injected-fault changes, derived from
//! the rows as the live recorder derives them), plus `/run/events` for the run's own events
//! (a bench test's steps, faults, run phase) and a `run` metadata record.
//!
//! Messages are in log-time order across all channels (one timeline for streaming readers).
//! Deterministic: log time = `t_s` in ns from epoch 0 (no wall clock), and the content is a
//! function of the values, the events and the metadata: the same CSVs give the same bytes,
//! whether given as text or as the columns parsed from it.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::{Seek, Write};

use mcap::records::{MessageHeader, Metadata};
use mcap::{McapError, WriteOptions};

use crate::mcap_out::{log_schema, signals_schema, SignalsJson};
use crate::{row_events, units_for, watch_of, Event};

/// The plant's truth columns' units (`<axis>.<signal>`, see [`units_for`]).
pub const PLANT_TRUTH_UNITS: [(&str, &str); 16] = [
    ("theta", "rad"),
    ("omega", "rad/s"),
    ("alpha", "rad/s^2"),
    ("current_a", "A"),
    ("target_current_a", "A"),
    ("motor_torque_nm", "N·m"),
    ("tau_friction", "N·m"),
    ("tau_gravity", "N·m"),
    ("tau_int", "N·m"),
    ("force_true_n", "N"),
    ("force_sensor_true_n", "N"),
    ("force_sensor_n", "N"),
    ("rope_tension_n", "N"),
    ("weight_n", "N"),
    ("encoder_counts", "counts"),
    ("tau_brake", "N·m"),
];

/// Errors of writing a run's MCAP.
#[derive(Debug, thiserror::Error)]
pub enum RunMcapError {
    /// A CSV that is not a header and rows of numbers.
    #[error("{source_name} CSV line {line}: {what}")]
    Csv {
        /// The source (`target`, `plant`).
        source_name: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        what: String,
    },
    /// Columns of different lengths, or a column count that is not the header's.
    #[error("{source_name} table: {what}")]
    Table {
        /// The source (`target`, `plant`).
        source_name: String,
        /// What is wrong.
        what: String,
    },
    /// The MCAP writer (or the file under it) failed.
    #[error("writing the MCAP: {0}")]
    Mcap(#[from] McapError),
}

/// One source's CSV record.
#[derive(Debug, Clone, Copy)]
pub struct CsvSource<'a> {
    /// The topics' prefix: `target` (capture.csv), `plant` (truth.csv).
    pub name: &'a str,
    /// The CSV text (header line, then rows of numbers; `t_s` is the time column).
    pub csv: &'a str,
    /// Units by signal name (see [`units_for`]).
    pub units: &'a [(&'a str, &'a str)],
}

/// One source's record as parsed columns (the run's own parse of its CSV: no second one).
#[derive(Debug, Clone)]
pub struct TableSource<'a> {
    /// The topics' prefix: `target`, `plant`.
    pub name: &'a str,
    /// Column names as in the CSV header (`t_s` is the time column).
    pub header: Vec<&'a str>,
    /// One column per header name, all of the same length (row `i` = element `i` of each).
    pub cols: Vec<&'a [f64]>,
    /// Units by signal name (see [`units_for`]).
    pub units: &'a [(&'a str, &'a str)],
    /// The CSV's cut last line was left out (said in the metadata as
    /// `<source>.cut_last_line`).
    pub cut_last_line: bool,
}

/// An event of the run itself (a bench test's step, fault, run phase).
#[derive(Debug, Clone)]
pub struct RunEvent {
    /// Time (s, the records' time base).
    pub t_s: f64,
    /// Its name (`step 2`, `fault 1`, `start`).
    pub name: String,
    /// What happened.
    pub detail: String,
}

/// What [`write_run_mcap`] wrote.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RunMcapSummary {
    /// Signal messages per source, in the sources' order.
    pub rows: Vec<u64>,
    /// Event messages, all channels.
    pub events: u64,
}

/// A CSV parsed column-major (what [`TableSource`] borrows).
struct Parsed {
    cut: bool,
    header: Vec<String>,
    cols: Vec<Vec<f64>>,
}

impl Parsed {
    fn source<'a>(&'a self, src: &CsvSource<'a>) -> TableSource<'a> {
        TableSource {
            name: src.name,
            header: self.header.iter().map(String::as_str).collect(),
            cols: self.cols.iter().map(Vec::as_slice).collect(),
            units: src.units,
            cut_last_line: self.cut,
        }
    }
}

fn parse_csv(src: &CsvSource<'_>) -> Result<Parsed, RunMcapError> {
    let err = |line: usize, what: String| RunMcapError::Csv {
        source_name: src.name.to_string(),
        line,
        what,
    };
    let mut lines = src.csv.lines();
    let header: Vec<String> = match lines.next() {
        Some(h) if !h.trim().is_empty() => h.split(',').map(|s| s.trim().to_string()).collect(),
        _ => return Err(err(1, "no header".into())),
    };
    let mut cols = vec![Vec::new(); header.len()];
    let body: Vec<&str> = lines.collect();
    // A last line without its newline may be cut (a killed writer): dropped if malformed.
    let open_end = !src.csv.ends_with('\n');
    let mut cut = false;
    for (i, line) in body.iter().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let row: Result<Vec<f64>, _> = line.split(',').map(|c| c.trim().parse::<f64>()).collect();
        let what = match row {
            Ok(r) if r.len() == header.len() => {
                for (c, v) in cols.iter_mut().zip(r) {
                    c.push(v);
                }
                continue;
            }
            Ok(r) => format!("{} cells, the header has {}", r.len(), header.len()),
            Err(e) => format!("not a number ({e})"),
        };
        if open_end && i + 1 == body.len() {
            cut = true;
            continue;
        }
        return Err(err(i + 2, what));
    }
    Ok(Parsed { cut, header, cols })
}

fn log_time(t_s: f64) -> u64 {
    if t_s.is_finite() && t_s > 0.0 {
        (t_s * 1e9).round() as u64
    } else {
        0
    }
}

fn write<W: Write + Seek>(
    w: &mut mcap::Writer<W>,
    channel: u16,
    seq: &mut u32,
    t: u64,
    j: &str,
) -> Result<(), McapError> {
    let s = *seq;
    *seq = s.wrapping_add(1);
    w.write_to_known_channel(
        &MessageHeader {
            channel_id: channel,
            sequence: s,
            log_time: t,
            publish_time: t,
        },
        j.as_bytes(),
    )
}

fn log_json(j: &mut String, t: u64, level: u8, message: &str, name: &str, kind: &str) {
    j.clear();
    let _ = write!(
        j,
        "{{\"timestamp\":{{\"sec\":{},\"nsec\":{}}},\"level\":{level},\"message\":{},\"name\":{},\"file\":\"\",\"line\":0,\"kind\":{}}}",
        t / 1_000_000_000,
        t % 1_000_000_000,
        serde_json::Value::from(message),
        serde_json::Value::from(name),
        serde_json::Value::from(kind),
    );
}

/// Writes the MCAP of a finished run into `out` from CSV texts: every CSV is checked before
/// the first byte is written, then as [`write_run_mcap_tables`].
pub fn write_run_mcap<W: Write + Seek>(
    out: W,
    sources: &[CsvSource<'_>],
    run_events: &[RunEvent],
    metadata: BTreeMap<String, String>,
) -> Result<RunMcapSummary, RunMcapError> {
    let parsed = sources
        .iter()
        .map(parse_csv)
        .collect::<Result<Vec<_>, _>>()?;
    let tables: Vec<TableSource<'_>> = parsed
        .iter()
        .zip(sources)
        .map(|(p, s)| p.source(s))
        .collect();
    write_run_mcap_tables(out, &tables, run_events, metadata)
}

/// Writes the MCAP of a finished run into `out` from the columns the run already parsed:
/// every source's rows and derived events, `run_events` on `/run/events`, `metadata` as the
/// `run` record. The tables are checked (a column per header name, equal lengths) before the
/// first byte is written. The same values give the bytes [`write_run_mcap`] gives for their
/// CSV.
pub fn write_run_mcap_tables<W: Write + Seek>(
    out: W,
    sources: &[TableSource<'_>],
    run_events: &[RunEvent],
    metadata: BTreeMap<String, String>,
) -> Result<RunMcapSummary, RunMcapError> {
    for src in sources {
        let err = |what: String| RunMcapError::Table {
            source_name: src.name.to_string(),
            what,
        };
        if src.cols.len() != src.header.len() {
            return Err(err(format!(
                "{} columns, the header has {}",
                src.cols.len(),
                src.header.len()
            )));
        }
        if let Some(c) = src.cols.iter().position(|c| c.len() != src.cols[0].len()) {
            return Err(err(format!(
                "column {} has {} rows, column {} has {}",
                src.header[c],
                src.cols[c].len(),
                src.header[0],
                src.cols[0].len()
            )));
        }
    }
    let mut metadata = metadata;
    for src in sources {
        if src.cut_last_line {
            metadata.insert(format!("{}.cut_last_line", src.name), "true".into());
        }
    }
    let mut w = WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(1 << 20))
        .library(format!("rig-record {}", env!("CARGO_PKG_VERSION")))
        .create(out)?;
    let s_log = w.add_schema(
        "foxglove.Log",
        "jsonschema",
        log_schema().to_string().as_bytes(),
    )?;
    let mut summary = RunMcapSummary::default();
    let mut j = String::with_capacity(2048);
    // Channels first, then every message in log-time order across the sources (ties: source
    // order, the run's events last), so that a streaming reader sees one timeline.
    struct Out<'p> {
        src: &'p TableSource<'p>,
        header: Vec<String>,
        rows: usize,
        t_index: Option<usize>,
        enc: SignalsJson,
        watch: Vec<crate::Watch>,
        c_sig: u16,
        c_ev: u16,
        seq: [u32; 2],
        next: usize,
        // The rows `next - 1` and `next`, gathered from the columns.
        last: Vec<f64>,
        row: Vec<f64>,
    }
    let mut outs = Vec::with_capacity(sources.len());
    for src in sources {
        let header: Vec<String> = src.header.iter().map(|h| h.to_string()).collect();
        let units = units_for(&header, src.units);
        let schema = signals_schema(&header, &units).to_string();
        let s_sig = w.add_schema("rig.Signals", "jsonschema", schema.as_bytes())?;
        let meta: BTreeMap<String, String> = header
            .iter()
            .zip(&units)
            .filter(|(_, u)| !u.is_empty())
            .map(|(h, u)| (format!("unit.{h}"), u.clone()))
            .collect();
        let c_sig = w.add_channel(s_sig, &format!("/{}/signals", src.name), "json", &meta)?;
        let c_ev = w.add_channel(
            s_log,
            &format!("/{}/events", src.name),
            "json",
            &BTreeMap::new(),
        )?;
        outs.push(Out {
            src,
            rows: src.cols.first().map_or(0, |c| c.len()),
            t_index: header.iter().position(|h| h == "t_s"),
            enc: SignalsJson::new(&header),
            watch: watch_of(&header),
            header,
            c_sig,
            c_ev,
            seq: [0; 2],
            next: 0,
            last: Vec::with_capacity(src.cols.len()),
            row: Vec::with_capacity(src.cols.len()),
        });
    }
    let c_run = w.add_channel(s_log, "/run/events", "json", &BTreeMap::new())?;
    let mut ordered: Vec<&RunEvent> = run_events.iter().collect();
    // A stable sort keeps ties as given.
    ordered.sort_by_key(|e| log_time(e.t_s));
    let mut run_next = 0usize;
    let mut run_seq = 0u32;
    let row_time = |o: &Out<'_>| -> Option<(f64, u64)> {
        if o.next >= o.rows {
            return None;
        }
        let t_s = o.t_index.map_or(0.0, |i| o.src.cols[i][o.next]);
        Some((t_s, log_time(t_s)))
    };
    let mut events: Vec<Event> = Vec::new();
    loop {
        // The source whose next row comes first.
        let mut best: Option<(usize, f64, u64)> = None;
        for (k, o) in outs.iter().enumerate() {
            if let Some((t_s, t)) = row_time(o) {
                if best.is_none_or(|(_, _, bt)| t < bt) {
                    best = Some((k, t_s, t));
                }
            }
        }
        let run_t = ordered.get(run_next).map(|e| log_time(e.t_s));
        match (best, run_t) {
            (None, None) => break,
            (Some((_, _, t)), Some(rt)) if rt < t => {}
            (Some((k, t_s, t)), _) => {
                let o = &mut outs[k];
                std::mem::swap(&mut o.last, &mut o.row);
                o.row.clear();
                let n = o.next;
                o.row.extend(o.src.cols.iter().map(|c| c[n]));
                o.enc.encode(&mut j, &o.row);
                write(&mut w, o.c_sig, &mut o.seq[0], t, &j)?;
                events.clear();
                let last: &[f64] = if n == 0 { &[] } else { &o.last };
                row_events(&o.header, &o.watch, last, &o.row, t_s, &mut events);
                for ev in &events {
                    log_json(&mut j, t, ev.level, &ev.message, o.src.name, ev.kind);
                    write(&mut w, o.c_ev, &mut o.seq[1], t, &j)?;
                    summary.events += 1;
                }
                o.next += 1;
                continue;
            }
            (None, Some(_)) => {}
        }
        // The run's next event.
        let ev = ordered[run_next];
        run_next += 1;
        let t = log_time(ev.t_s);
        let level = if ev.name.starts_with("fault") { 3 } else { 2 };
        let message = format!("{}: {}", ev.name, ev.detail);
        log_json(&mut j, t, level, &message, "run", "run");
        write(&mut w, c_run, &mut run_seq, t, &j)?;
        summary.events += 1;
    }
    summary.rows = outs.iter().map(|o| o.rows as u64).collect();
    w.write_metadata(&Metadata {
        name: "run".into(),
        metadata,
    })?;
    w.finish()?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn sources<'a>(cap: &'a str, truth: &'a str) -> [CsvSource<'a>; 2] {
        [
            CsvSource {
                name: "target",
                csv: cap,
                units: &[("theta", "rad")],
            },
            CsvSource {
                name: "plant",
                csv: truth,
                units: &PLANT_TRUTH_UNITS,
            },
        ]
    }

    const CAP: &str = "cycle,t_s,running,x.theta,x.statusword\n0,0,0,0.1,592\n1,0.001,1,0.25,567\n2,0.002,1,NaN,567\n";
    const TRUTH: &str = "t_s,x.theta,faults\n0,0.1,0\n0.001,0.2500000001,4\n";

    fn write(cap: &str, truth: &str, ev: &[RunEvent]) -> Result<Vec<u8>, RunMcapError> {
        let mut c = Cursor::new(Vec::new());
        let meta = BTreeMap::from([("test".to_string(), "t1".to_string())]);
        write_run_mcap(&mut c, &sources(cap, truth), ev, meta)?;
        Ok(c.into_inner())
    }

    #[test]
    fn every_row_and_event_is_in_the_file_and_the_same_input_gives_the_same_bytes() {
        let ev = [
            RunEvent {
                t_s: 0.002,
                name: "stop".into(),
                detail: "run phase ended".into(),
            },
            RunEvent {
                t_s: 0.001,
                name: "start".into(),
                detail: "run phase".into(),
            },
        ];
        let a = write(CAP, TRUTH, &ev).unwrap();
        assert_eq!(a, write(CAP, TRUTH, &ev).unwrap(), "deterministic");
        let mut by_topic: BTreeMap<String, Vec<(u64, serde_json::Value)>> = BTreeMap::new();
        let mut file_order = Vec::new();
        for m in mcap::MessageStream::new(&a).unwrap() {
            let m = m.unwrap();
            file_order.push(m.log_time);
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            by_topic
                .entry(m.channel.topic.clone())
                .or_default()
                .push((m.log_time, v));
        }
        // One timeline in the file: the sources' rows and the run's events interleaved.
        assert!(
            file_order.windows(2).all(|w| w[0] <= w[1]),
            "{file_order:?}"
        );
        let sig = &by_topic["/target/signals"];
        assert_eq!(sig.len(), 3);
        assert_eq!(sig[1].0, 1_000_000, "log time is t_s, no wall clock");
        assert_eq!(sig[1].1["x"]["theta"], 0.25);
        assert_eq!(sig[1].1["running"], 1.0);
        assert!(sig[2].1["x"]["theta"].is_null(), "NaN is null");
        let truth = &by_topic["/plant/signals"];
        assert_eq!(truth.len(), 2);
        assert_eq!(truth[1].1["x"]["theta"], 0.2500000001);
        let msgs = |t: &str| -> Vec<String> {
            by_topic[t]
                .iter()
                .map(|(_, v)| v["message"].as_str().unwrap().to_string())
                .collect()
        };
        assert_eq!(
            msgs("/target/events"),
            [
                "x: SWITCH ON DISABLED (statusword 0x0250)",
                // Same row: in column order.
                "running",
                "x: SWITCH ON DISABLED -> OPERATION ENABLED (statusword 0x0237)",
            ]
        );
        assert_eq!(msgs("/plant/events"), ["injected faults 0x0 -> 0x4"]);
        // In time order.
        assert_eq!(
            msgs("/run/events"),
            ["start: run phase", "stop: run phase ended"]
        );
        // Units as channel metadata (the plant's table for the truth).
        let summary = mcap::Summary::read(&a).unwrap().unwrap();
        let plant = summary
            .channels
            .values()
            .find(|c| c.topic == "/plant/signals")
            .unwrap();
        assert_eq!(plant.metadata["unit.x.theta"], "rad");
        assert_eq!(plant.metadata["unit.t_s"], "s");
        assert!(!summary.chunk_indexes.is_empty());
    }

    #[test]
    fn a_bad_csv_is_an_error_before_anything_is_written() {
        let e = write("t_s,a\n0,1\n0.001,x\n", TRUTH, &[]).unwrap_err();
        assert!(e.to_string().contains("target CSV line 3"), "{e}");
        // Cut in the middle of the last line (no newline): that line is left out, and said.
        let a = write("t_s,a\n0,1\n0.001,2\n0.0", TRUTH, &[]).unwrap();
        let rows = mcap::MessageStream::new(&a)
            .unwrap()
            .filter_map(Result::ok)
            .filter(|m| m.channel.topic == "/target/signals")
            .count();
        assert_eq!(rows, 2);
        let meta = mcap::read::LinearReader::new(&a)
            .unwrap()
            .filter_map(Result::ok)
            .find_map(|r| match r {
                mcap::records::Record::Metadata(m) => Some(m.metadata),
                _ => None,
            })
            .unwrap();
        assert_eq!(meta["target.cut_last_line"], "true");
        assert!(!meta.contains_key("plant.cut_last_line"));
        let e = write("t_s,a\n0,1\n0.0\n", TRUTH, &[]).unwrap_err();
        assert!(e.to_string().contains("target CSV line 3"), "{e}");
        let e = write(CAP, "t_s,a\n0,1,2\n", &[]).unwrap_err();
        assert!(e.to_string().contains("plant CSV line 2"), "{e}");
        assert!(write("", TRUTH, &[]).is_err());
    }

    #[test]
    fn parsed_columns_give_the_bytes_of_their_csv() {
        let ev = [RunEvent {
            t_s: 0.001,
            name: "start".into(),
            detail: "run phase".into(),
        }];
        let from_csv = write(CAP, TRUTH, &ev).unwrap();
        // The same values as columns, parsed elsewhere (as the run's analysis does).
        let columns = |csv: &str| -> (Vec<String>, Vec<Vec<f64>>) {
            let mut lines = csv.lines();
            let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
            let mut cols = vec![Vec::new(); header.len()];
            for l in lines {
                for (c, v) in cols.iter_mut().zip(l.split(',')) {
                    c.push(v.parse::<f64>().unwrap());
                }
            }
            (header, cols)
        };
        let (ch, cc) = columns(CAP);
        let (th, tc) = columns(TRUTH);
        let src = sources(CAP, TRUTH);
        let table = |h: &'static [String], c: &'static [Vec<f64>], i: usize| TableSource {
            name: src[i].name,
            header: h.iter().map(String::as_str).collect(),
            cols: c.iter().map(Vec::as_slice).collect(),
            units: src[i].units,
            cut_last_line: false,
        };
        let (ch, cc, th, tc) = (ch.leak(), cc.leak(), th.leak(), tc.leak());
        let tables = [table(ch, cc, 0), table(th, tc, 1)];
        let meta = BTreeMap::from([("test".to_string(), "t1".to_string())]);
        let mut c = Cursor::new(Vec::new());
        let summary = write_run_mcap_tables(&mut c, &tables, &ev, meta.clone()).unwrap();
        assert_eq!(summary.rows, [3, 2]);
        assert!(c.into_inner() == from_csv, "the same bytes as from the CSV");
        // A cut last line is said in the metadata as from a CSV.
        let mut cut = tables.clone();
        cut[1].cut_last_line = true;
        let mut c = Cursor::new(Vec::new());
        write_run_mcap_tables(&mut c, &cut, &ev, meta.clone()).unwrap();
        let bytes = c.into_inner();
        let m = mcap::read::LinearReader::new(&bytes)
            .unwrap()
            .filter_map(Result::ok)
            .find_map(|r| match r {
                mcap::records::Record::Metadata(m) => Some(m.metadata),
                _ => None,
            })
            .unwrap();
        assert_eq!(m["plant.cut_last_line"], "true");
        // Tables that do not hold together are errors before anything is written.
        let mut bad = tables.clone();
        bad[0].cols.pop();
        let mut c = Cursor::new(Vec::new());
        let e = write_run_mcap_tables(&mut c, &bad, &ev, meta.clone()).unwrap_err();
        assert!(e.to_string().contains("target table: 4 columns"), "{e}");
        assert!(c.into_inner().is_empty());
        let mut bad = tables.clone();
        bad[1].cols[2] = &tc[2][..1];
        let e = write_run_mcap_tables(Cursor::new(Vec::new()), &bad, &ev, meta).unwrap_err();
        assert!(
            e.to_string()
                .contains("plant table: column faults has 1 rows"),
            "{e}"
        );
    }
}
