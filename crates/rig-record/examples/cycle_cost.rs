//! What a recording costs the cycle thread itself: the frame tap's push per frame (realtime:
//! a monotonic clock read and an SPSC ring push), measured as the difference between sends on
//! a tapped and on a plain bus, in interleaved batches while the recorder's writer thread
//! drains the ring into a candump log. (The capture row push is the same with and without
//! `--record`: the capture runs either way.)
//!
//!   cargo run -p rig-record --example cycle_cost [BATCHES=200]   (add --release: optimized)

use std::collections::BTreeMap;
use std::time::Instant;

use rig_can::{CanBus, CanFrame, MemoryHub};
use rig_record::{start_capture, RecordOptions};

const PER_BATCH: u32 = 10_000;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let batches: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(200);
    let dir = std::env::temp_dir().join(format!("rig-record-cost-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let opts = RecordOptions {
        files: vec![dir.join("cost.log")],
        source: "target".into(),
        header: vec!["cycle".into(), "t_s".into()],
        units: vec![String::new(), "s".into()],
        metadata: BTreeMap::new(),
        // Realtime: the tap reads the clock per frame (the dearer case).
        lockstep_period_ns: None,
        iface: "can0".into(),
        frame_capacity: 1 << 16,
    };
    let mut cap = start_capture(None, &opts, 1 << 12)?;
    let hub = MemoryHub::new();
    let mut plain = hub.connect();
    let mut tapped = cap.tap_bus(hub.connect());
    let sink = cap.sink.take();
    let f = CanFrame::new(0x201, &[1, 2, 3, 4, 5, 6, 7, 8])?;
    let (mut p, mut t) = (Vec::new(), Vec::new());
    for b in 0..batches {
        // Alternate the order so that drift falls on both alike.
        for side in [b % 2, 1 - b % 2] {
            let start = Instant::now();
            for _ in 0..PER_BATCH {
                if side == 0 {
                    plain.send(&f)?;
                } else {
                    tapped.send(&f)?;
                }
            }
            let ns = start.elapsed().as_nanos() as f64 / f64::from(PER_BATCH);
            if side == 0 { &mut p } else { &mut t }.push(ns);
        }
        // Let the writer drain (a cycle sends a few frames per ms, not 10 000 at once).
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    drop(sink);
    let rec = cap.finish()?.record.unwrap_or_default();
    let (mp, mt) = (median(&mut p), median(&mut t));
    println!(
        "send per frame, median of {batches} batches of {PER_BATCH}: plain {mp:.1} ns, tapped {mt:.1} ns, tap {:.1} ns",
        mt - mp
    );
    println!(
        "frames written {}, dropped {} (a drop costs the cycle the same push attempt)",
        rec.files.first().map_or(0, |f| f.frames),
        rec.dropped_frames
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
