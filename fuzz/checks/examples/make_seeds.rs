//! Writes the seed corpora under fuzz/corpus/ (run once; the output is committed):
//! `cargo run -p rig-fuzz-checks --example make_seeds`.
//!
//! Frames come from a recorded clean lockstep run (target-rt's master and application against
//! plant-emulator, in process); files are the shipped ones (tests/data/faults/*, the mapping
//! in docs/fmu.md) and what the programs write (friction model, load specs, PATCH and capture
//! bodies built from target-rt's real schema).

use std::path::{Path, PathBuf};

use rig_can::udp::codec::{encode, MAX_ENCODED_LEN};
use rig_can::CanFrame;
use rig_params::ParamSet;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn write(target: &str, name: &str, data: &[u8]) {
    let dir = root().join("fuzz/corpus").join(target);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join(name), data).unwrap();
}

fn cansend(f: &CanFrame) -> String {
    let hex: String = f.data().iter().map(|b| format!("{b:02X}")).collect();
    format!("{:03X}#{hex}", f.id())
}

fn main() {
    let run = rig_fuzz_checks::master::record_run(120);
    assert!(run.len() > 200, "{} frames", run.len());
    // One of each distinct (COB-ID, length) from the run, so that the corpus stays small.
    let mut kinds: Vec<CanFrame> = Vec::new();
    for f in &run {
        if !kinds.iter().any(|k| k.id() == f.id() && k.len() == f.len()) {
            kinds.push(*f);
        }
    }
    for (i, f) in kinds.iter().enumerate() {
        let mut buf = [0u8; MAX_ENCODED_LEN];
        let n = encode(f, 1_700_000_000.25 + i as f64, &mut buf).unwrap();
        write(
            "can_msgpack",
            &format!("run-{i:03}-{:03x}", f.id()),
            &buf[..n],
        );
        write(
            "can_text",
            &format!("run-{i:03}-{:03x}", f.id()),
            cansend(f).as_bytes(),
        );
    }
    for (i, s) in [
        "1ABCDEF0#00.11.22",
        "123#R",
        "123#R8",
        "123##1AABBCCDDEEFF0011",
        "7FF#",
    ]
    .iter()
    .enumerate()
    {
        write("can_text", &format!("form-{i}"), s.as_bytes());
    }
    // NMT / heartbeat / EMCY: [selector, id lo, id hi, data..] chunks of 11 bytes.
    let mut chunks = Vec::new();
    for f in run.iter().filter(|f| {
        let id = f.id();
        id == 0 || (0x080..0x100).contains(&id) || (0x700..0x780).contains(&id)
    }) {
        let mut c = [0u8; 11];
        c[0] = ((f.len() as u8) << 4) | 4;
        c[1..3].copy_from_slice(&(f.id() as u16).to_le_bytes());
        c[3..3 + f.len()].copy_from_slice(f.data());
        chunks.extend_from_slice(&c);
        if chunks.len() > 11 * 40 {
            break;
        }
    }
    write("nmt_hb_emcy", "run", &chunks);
    // EMCY 0x2310 of node 1, heartbeat timeout, reset node, reset comm.
    let mut extra = Vec::new();
    for (id, d) in [
        (0x081u16, vec![0x10, 0x23, 0x03, 0, 0, 0, 0, 0]),
        (0x701, vec![0x7F]),
        (0x000, vec![0x81, 0x01]),
        (0x000, vec![0x82, 0x00]),
        (0x000, vec![0x01, 0x00]),
    ] {
        let mut c = [0u8; 11];
        c[0] = ((d.len() as u8) << 4) | 0x0C;
        c[1..3].copy_from_slice(&id.to_le_bytes());
        c[3..3 + d.len()].copy_from_slice(&d);
        extra.extend_from_slice(&c);
    }
    write("nmt_hb_emcy", "emcy-reset", &extra);

    // Structured targets: byte strings of a few sizes (arbitrary decodes any bytes).
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut rnd = |n: usize| -> Vec<u8> {
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x as u8
            })
            .collect()
    };
    for t in ["sdo_server", "pdo_mapping", "emulator", "master"] {
        for (i, n) in [16usize, 64, 256, 1024].iter().enumerate() {
            let mut d = rnd(*n);
            if t == "master" {
                d[0] = 200; // warm-up cycles: reach the run phase first
            }
            write(t, &format!("random-{i}"), &d);
        }
    }

    // Files.
    for e in std::fs::read_dir(root().join("tests/data/faults")).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        write("fault_scenario", &name, &std::fs::read(&p).unwrap());
    }
    let fmu_md = std::fs::read_to_string(root().join("docs/fmu.md")).unwrap();
    if let Some(start) = fmu_md.find("```json\n{\n  \"axes\"") {
        let body = &fmu_md[start + 8..];
        let end = body.find("```").unwrap();
        write("fmu_mapping", "docs-fmu-md.json", &body.as_bytes()[..end]);
    }
    let rig = rig_fmu_host::mapping::FmuMapping::rig_plant();
    write(
        "fmu_mapping",
        "rig-plant.json",
        serde_json::to_string_pretty(&rig).unwrap().as_bytes(),
    );
    let fm = target_rt::app::AppParams::default().friction;
    write(
        "friction_model",
        "default.json",
        fm.to_json_string().unwrap().as_bytes(),
    );
    let fitted = rig_estimation::FrictionModel {
        fc_pos: 1.12,
        b_pos: 0.41,
        fc_neg: 1.05,
        b_neg: 0.38,
        ..fm
    };
    write(
        "friction_model",
        "fitted.json",
        fitted.to_json_string().unwrap().as_bytes(),
    );
    write(
        "friction_model",
        "minimal.json",
        br#"{"fc_pos":1,"b_pos":2,"fc_neg":1,"b_neg":2,"k":1}"#,
    );
    for (i, s) in [
        "none",
        "paper",
        "rope:2=1,4=2,6=0",
        "force:const:5",
        "force:sine:10:0.5",
        "force:sweep:1:10:0:30",
    ]
    .iter()
    .enumerate()
    {
        write("load_spec", &format!("form-{i}"), s.as_bytes());
    }
    let rope = rig_physics::LoadConfig::Rope(rig_physics::RopeLoad::default());
    write(
        "load_spec",
        "file-rope",
        format!("@{}", serde_json::to_string(&rope).unwrap()).as_bytes(),
    );

    // PATCH bodies: every parameter at its default, and a few edits; with and without If-Match.
    let p = target_rt::app::AppParams::default();
    let mut all = serde_json::Map::new();
    for spec in target_rt::app::AppParams::schema() {
        all.insert(spec.name.into(), p.get(spec.name).unwrap().to_json());
    }
    let bodies = [
        serde_json::Value::Object(all).to_string(),
        r#"{"kp_pos": 40.0}"#.to_owned(),
        r#"{"observer_g": 150, "estimator": "dob"}"#.to_owned(),
        r#"{"period_us": 2000}"#.to_owned(),
        r#"{"nope": 1}"#.to_owned(),
    ];
    for (i, b) in bodies.iter().enumerate() {
        write(
            "http_patch",
            &format!("body-{i}"),
            &[&[0u8][..], b.as_bytes()].concat(),
        );
        for (j, m) in [&b"\"0\""[..], b"*", b"W/\"0\", \"1\""].iter().enumerate() {
            let d = [&[1u8, m.len() as u8][..], m, b.as_bytes()].concat();
            write("http_patch", &format!("if-match-{i}-{j}"), &d);
        }
    }
    for (i, b) in [
        r#"{"signals": ["ramp", "sine"], "decimation": 2, "length": 8, "pre_trigger": 3, "trigger": {"signal": "ramp", "level": 50.5, "edge": "rising"}}"#,
        r#"{"signals": ["sine"], "length": 100}"#,
        r#"{"signals": ["ramp"], "length": 5, "trigger": {"signal": "ramp", "level": 1, "edge": "falling"}}"#,
    ]
    .iter()
    .enumerate()
    {
        write("http_capture", &format!("body-{i}"), b.as_bytes());
    }
    println!("{} frames recorded, {} kinds", run.len(), kinds.len());
}
