//! A finished run's MCAP, written from its CSV records after the run (`target-rt test`,
//! experiments and sweeps: `capture.mcap` beside `capture.csv` / `truth.csv`). Nothing of it
//! runs while the cycle does.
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
//! function of the CSV text, the events and the metadata: the same CSVs give the same bytes.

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

struct Parsed {
    cut: bool,
    header: Vec<String>,
    rows: Vec<Vec<f64>>,
    t_index: Option<usize>,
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
    let mut rows = Vec::new();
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
                rows.push(r);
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
    let t_index = header.iter().position(|h| h == "t_s");
    Ok(Parsed {
        cut,
        header,
        rows,
        t_index,
    })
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

/// Writes the MCAP of a finished run into `out`: every source's rows and derived events,
/// `run_events` on `/run/events`, `metadata` as the `run` record. Every CSV is checked before
/// the first byte is written.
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
    let mut metadata = metadata;
    for (src, p) in sources.iter().zip(&parsed) {
        if p.cut {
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
        p: &'p Parsed,
        name: &'p str,
        enc: SignalsJson,
        watch: Vec<crate::Watch>,
        c_sig: u16,
        c_ev: u16,
        seq: [u32; 2],
        next: usize,
    }
    let mut outs = Vec::with_capacity(sources.len());
    for (src, p) in sources.iter().zip(&parsed) {
        let units = units_for(&p.header, src.units);
        let schema = signals_schema(&p.header, &units).to_string();
        let s_sig = w.add_schema("rig.Signals", "jsonschema", schema.as_bytes())?;
        let meta: BTreeMap<String, String> = p
            .header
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
            p,
            name: src.name,
            enc: SignalsJson::new(&p.header),
            watch: watch_of(&p.header),
            c_sig,
            c_ev,
            seq: [0; 2],
            next: 0,
        });
    }
    let c_run = w.add_channel(s_log, "/run/events", "json", &BTreeMap::new())?;
    let mut ordered: Vec<&RunEvent> = run_events.iter().collect();
    // A stable sort keeps ties as given.
    ordered.sort_by_key(|e| log_time(e.t_s));
    let mut run_next = 0usize;
    let mut run_seq = 0u32;
    let row_time = |o: &Out<'_>| -> Option<(f64, u64)> {
        let row = o.p.rows.get(o.next)?;
        let t_s = o.p.t_index.and_then(|i| row.get(i).copied()).unwrap_or(0.0);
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
                let row = &o.p.rows[o.next];
                o.enc.encode(&mut j, row);
                write(&mut w, o.c_sig, &mut o.seq[0], t, &j)?;
                events.clear();
                let last: &[f64] = match o.next {
                    0 => &[],
                    n => &o.p.rows[n - 1],
                };
                row_events(&o.p.header, &o.watch, last, row, t_s, &mut events);
                for ev in &events {
                    log_json(&mut j, t, ev.level, &ev.message, o.name, ev.kind);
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
    summary.rows = outs.iter().map(|o| o.p.rows.len() as u64).collect();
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
}
