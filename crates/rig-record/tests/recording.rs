//! The recorder end to end in-process: the cycle side (capture push, tapped bus) allocates
//! nothing; a write error stops that file only, with a message, and the capture goes on;
//! drops are counted in the report and in the record.

use std::collections::BTreeMap;
use std::path::PathBuf;

use rig_can::{CanBus, CanFrame, MemoryHub, Outbox};
use rig_record::{start_capture, RecordOptions};

#[global_allocator]
static ALLOC: rig_rt::alloc_count::CountingAlloc = rig_rt::alloc_count::CountingAlloc;

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rig-record-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn options(files: Vec<PathBuf>) -> RecordOptions {
    RecordOptions {
        files,
        source: "target".into(),
        header: ["cycle", "t_s", "x.theta", "x.statusword"]
            .iter()
            .map(|s| s.to_string())
            .collect(),
        units: vec!["".into(), "s".into(), "rad".into(), "".into()],
        metadata: BTreeMap::from([("mode".to_string(), "lockstep".to_string())]),
        lockstep_period_ns: Some(1_000_000),
        iface: "can0".into(),
        frame_capacity: 4096,
    }
}

#[test]
fn the_cycle_side_of_a_recording_allocates_nothing() {
    let d = dir("alloc");
    let files = ["r.mcap", "r.mf4", "r.log", "r.asc"]
        .map(|f| d.join(f))
        .to_vec();
    let mut cap = start_capture(Some(&d.join("c.csv")), &options(files), 1 << 12).unwrap();
    let hub = MemoryHub::new();
    let mut bus = cap.tap_bus(hub.connect());
    let mut peer = hub.connect();
    let mut sink = cap.sink.take().unwrap();
    let mut out = Outbox::default();
    out.push(CanFrame::new(0x080, &[]).unwrap());
    out.push(CanFrame::new(0x201, &[1, 2, 3, 4]).unwrap());
    let reply = CanFrame::new(0x181, &[0x37, 0x02, 0, 0, 0, 0, 0, 0]).unwrap();
    // Warm-up outside the count (first use of the rings and the bus).
    assert_eq!(bus.send_outbox(&out), 0);
    while peer.try_recv().unwrap().is_some() {}
    let (n, rows) = rig_rt::alloc_count::count(|| {
        let mut rows = 0u64;
        for k in 0..500u64 {
            if bus.send_outbox(&out) != 0 || bus.send(&out.iter().next().copied().unwrap()).is_err()
            {
                break;
            }
            while let Ok(Some(_)) = peer.try_recv() {}
            if peer.send(&reply).is_err() {
                break;
            }
            while let Ok(Some(_)) = bus.try_recv() {}
            let sw = if k < 100 { 0x0250 } else { 0x0237 };
            sink.push(&[k as f64, k as f64 * 1e-3, k as f64 * 0.01, f64::from(sw)]);
            rows += 1;
        }
        rows
    });
    assert_eq!(rows, 500);
    assert_eq!(n.allocations, 0, "{n:?}");
    drop(sink);
    drop(bus);
    let r = cap.finish().unwrap();
    let rec = r.record.unwrap();
    assert_eq!(r.csv.unwrap().rows, 500);
    assert_eq!(rec.dropped_rows + rec.dropped_frames, 0);
    for f in &rec.files {
        assert!(f.error.is_none(), "{f:?}");
        // 2 warm-up + 500 x 4 frames (3 sent, 1 received).
        assert_eq!(f.frames, 2 + 500 * 4, "{f:?}");
    }
    assert_eq!(rec.files[0].rows, 500);
    // The drive's state change is an event (initial state + one change).
    assert_eq!(rec.files[0].events, 2);
    let log = std::fs::read_to_string(d.join("r.log")).unwrap();
    assert_eq!(log.lines().count(), 2 + 500 * 4);
    assert!(log.lines().nth(1).unwrap().ends_with("can0 201#01020304 T"));
    let asc = std::fs::read_to_string(d.join("r.asc")).unwrap();
    assert!(asc.ends_with("End TriggerBlock\n"));
    // RIG_RECORD_KEEP=1 keeps the files (to open them in the tools by hand).
    if std::env::var_os("RIG_RECORD_KEEP").is_none() {
        let _ = std::fs::remove_dir_all(&d);
    }
}

#[test]
fn a_write_error_stops_that_file_and_the_rest_goes_on() {
    let d = dir("full");
    // /dev/full: every write fails with ENOSPC (once the buffer is flushed); a symlink to it
    // gives the file name its format.
    let full = d.join("full.log");
    let _ = std::fs::remove_file(&full);
    std::os::unix::fs::symlink("/dev/full", &full).unwrap();
    let files = vec![full, d.join("ok.log")];
    let mut cap = start_capture(None, &options(files), 1 << 12).unwrap();
    let hub = MemoryHub::new();
    let mut bus = cap.tap_bus(hub.connect());
    let mut sink = cap.sink.take().unwrap();
    let f = CanFrame::new(0x080, &[]).unwrap();
    for k in 0..20_000u64 {
        bus.send(&f).unwrap();
        sink.push(&[k as f64, k as f64 * 1e-3, 0.0, 0.0]);
        if k % 1000 == 0 {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
    }
    drop(sink);
    let rec = cap.finish().unwrap().record.unwrap();
    let err = rec.files[0]
        .error
        .as_deref()
        .expect("the full file's error");
    assert!(err.contains("recording to it stopped"), "{err}");
    assert!(rec.files[1].error.is_none());
    assert_eq!(rec.files[1].frames + rec.dropped_frames, 20_000);
    assert_eq!(
        std::fs::read_to_string(d.join("ok.log"))
            .unwrap()
            .lines()
            .count() as u64,
        rec.files[1].frames
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn drops_are_counted_in_the_report_and_the_mcap_metadata() {
    let d = dir("drops");
    let path = d.join("drops.mcap");
    let mut opts = options(vec![path.clone()]);
    // The smallest rings: a writer that formats JSON per frame cannot keep up with a tight loop.
    opts.frame_capacity = 64;
    let mut cap = start_capture(None, &opts, 16).unwrap();
    let hub = MemoryHub::new();
    let mut bus = cap.tap_bus(hub.connect());
    let mut sink = cap.sink.take().unwrap();
    let f = CanFrame::new(0x181, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap();
    const N: u64 = 200_000;
    for k in 0..N {
        bus.send(&f).unwrap();
        if k % 4 == 0 {
            sink.push(&[k as f64, k as f64 * 1e-3, 0.0, 0.0]);
        }
    }
    drop(sink);
    let res = cap.finish().unwrap();
    let rec = res.record.unwrap();
    let file = &rec.files[0];
    assert!(file.error.is_none(), "{:?}", file.error);
    assert!(rec.dropped_frames > 0 && rec.dropped_rows > 0, "{rec:?}");
    assert_eq!(file.frames + rec.dropped_frames, N);
    assert_eq!(file.rows + rec.dropped_rows, N / 4);
    // The file says the same: its message counts and the `recording` metadata record.
    let bytes = std::fs::read(&path).unwrap();
    let (mut can, mut rows) = (0u64, 0u64);
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        match m.unwrap().channel.topic.as_str() {
            "/target/can" => can += 1,
            "/target/signals" => rows += 1,
            _ => {}
        }
    }
    assert_eq!((can, rows), (file.frames, file.rows));
    let meta = mcap::read::LinearReader::new(&bytes)
        .unwrap()
        .filter_map(Result::ok)
        .find_map(|r| match r {
            mcap::records::Record::Metadata(m) if m.name == "recording" => Some(m.metadata),
            _ => None,
        })
        .expect("the recording metadata");
    assert_eq!(meta["dropped_frames"], rec.dropped_frames.to_string());
    assert_eq!(meta["dropped_rows"], rec.dropped_rows.to_string());
    assert_eq!(meta["frames"], file.frames.to_string());
    let _ = std::fs::remove_dir_all(&d);
}
