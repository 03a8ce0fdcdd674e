use super::*;
use rig_canopen::sdo::{SdoClient, SdoClientEvent};

fn vendor_dir() -> std::path::PathBuf {
    std::env::var_os("RIG_EDS_DIR").map_or_else(
        || std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/eds"),
        std::path::PathBuf::from,
    )
}

fn vendor(prefix: &str, id: u8) -> (EdsNode, EdsFile) {
    let dir = vendor_dir();
    let path = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e} (set RIG_EDS_DIR)", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with(prefix))
        })
        .unwrap_or_else(|| panic!("no {prefix}*.eds in {}", dir.display()));
    let node = NodeId::new(id).expect("valid id");
    let mut n = EdsNode::from_file(node, &path).unwrap_or_else(|e| panic!("{e}"));
    n.core.boot(0, &mut Outbox::default());
    let f = EdsFile::parse(&std::fs::read(&path).expect("read")).expect("parse");
    (n, f)
}

const FILES: [&str; 5] = ["maxon", "faulhaber", "technosoft", "zeroerr", "trinamic"];

/// One SDO transfer against the node, frame by frame.
fn transfer(n: &mut EdsNode, c: &mut SdoClient, first: CanFrame) -> SdoClientEvent {
    let mut to_node = Some(first);
    for _ in 0..200 {
        let Some(f) = to_node.take() else { break };
        let mut out = Outbox::default();
        n.on_frame(&f, 0, &mut out);
        for r in out.iter() {
            match c.on_frame(r, 0) {
                SdoClientEvent::Send(next) => to_node = Some(next),
                SdoClientEvent::None => {}
                done => return done,
            }
        }
    }
    SdoClientEvent::None
}

fn upload(n: &mut EdsNode, index: u16, sub: u8) -> Result<Vec<u8>, SdoAbort> {
    let mut c = SdoClient::new();
    let id = n.core.id();
    let first = c.upload(id, index, sub, 0);
    match transfer(n, &mut c, first) {
        SdoClientEvent::UploadDone { data } => Ok(data.as_slice().to_vec()),
        SdoClientEvent::Aborted(a) => Err(a),
        other => panic!("0x{index:04X}sub{sub}: {other:?}"),
    }
}

fn download(n: &mut EdsNode, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
    let mut c = SdoClient::new();
    let id = n.core.id();
    let first = c.download(id, index, sub, data, 0).expect("fits");
    match transfer(n, &mut c, first) {
        SdoClientEvent::DownloadDone => Ok(()),
        SdoClientEvent::Aborted(a) => Err(a),
        other => panic!("0x{index:04X}sub{sub}: {other:?}"),
    }
}

/// Every readable entry of every vendor file uploads as the file's default (for a fixed-size
/// type: the default the reader computes, checked independently against python canopen's
/// import_od in tests/python/test_vendor_eds.py).
#[test]
fn sdo_upload_of_every_object_is_the_eds_default() {
    for prefix in FILES {
        let (mut n, f) = vendor(prefix, 5);
        let mut checked = 0;
        for o in &f.objects {
            for s in &o.subs {
                let got = upload(&mut n, o.index, s.sub);
                if s.access == rig_canopen::od::Access::Wo {
                    assert_eq!(got, Err(SdoAbort::WRITE_ONLY), "{prefix} 0x{:04X}", o.index);
                    continue;
                }
                let got =
                    got.unwrap_or_else(|a| panic!("{prefix} 0x{:04X}sub{}: {a}", o.index, s.sub));
                let want = n.core.od.entry(o.index, s.sub).map(|e| e.default.to_vec());
                assert_eq!(
                    Ok(got.clone()),
                    want,
                    "{prefix} 0x{:04X}sub{}",
                    o.index,
                    s.sub
                );
                if let (Some(v), Some(_)) = (f.default_value(o.index, s.sub, 5), s.default.as_ref())
                {
                    let (b, len) = v.to_le();
                    assert_eq!(
                        got,
                        b[..len].to_vec(),
                        "{prefix} 0x{:04X}sub{}",
                        o.index,
                        s.sub
                    );
                }
                checked += 1;
            }
        }
        assert!(checked > 100, "{prefix}: {checked}");
    }
}

#[test]
fn unclaimed_modes_are_refused_and_claimed_ones_taken() {
    let claimed = [
        ("maxon", DEFAULT_SUPPORTED_MODES),
        ("faulhaber", 0x25),
        ("technosoft", 0x001F_0065),
        ("zeroerr", 909),
        ("trinamic", 0xA5),
    ];
    for (prefix, modes) in claimed {
        let (mut n, _) = vendor(prefix, 7);
        assert_eq!(n.supported_modes(), modes, "{prefix}");
        assert_eq!(
            upload(&mut n, 0x6502, 0),
            Ok(modes.to_le_bytes().to_vec()),
            "{prefix}"
        );
        for (mode, bit) in MODE_BITS {
            let r = download(&mut n, 0x6060, 0, &[mode as u8]);
            if modes & bit != 0 {
                assert_eq!(r, Ok(()), "{prefix} mode {mode}");
                assert_eq!(upload(&mut n, 0x6061, 0), Ok(vec![mode as u8]), "{prefix}");
            } else {
                assert_eq!(r, Err(SdoAbort::VALUE_RANGE), "{prefix} mode {mode}");
            }
        }
        assert_eq!(
            download(&mut n, 0x6060, 0, &[0xFF]),
            Err(SdoAbort::VALUE_RANGE),
            "{prefix}"
        );
    }
}

#[test]
fn missing_defaults_are_filled_and_survive_a_reset() {
    let (mut n, _) = vendor("maxon", 9);
    assert_eq!(
        upload(&mut n, 0x1000, 0),
        Ok(0x0002_0192u32.to_le_bytes().to_vec())
    );
    assert_eq!(
        upload(&mut n, 0x1018, 1),
        Ok(0xFBu32.to_le_bytes().to_vec())
    );
    let reset = CanFrame::new(0, &[0x81, 9]).expect("frame");
    let mut out = Outbox::default();
    n.on_frame(&reset, 0, &mut out);
    assert_eq!(
        upload(&mut n, 0x1000, 0),
        Ok(0x0002_0192u32.to_le_bytes().to_vec())
    );
    assert_eq!(
        upload(&mut n, 0x6502, 0),
        Ok(DEFAULT_SUPPORTED_MODES.to_le_bytes().to_vec())
    );
}

#[test]
fn limits_from_0x6060_give_the_modes() {
    let eds = "[6060]\nDataType=2\nAccessType=rw\nLowLimit=1\nHighLimit=3\n[6502]\nDataType=7\nAccessType=ro\n";
    let f = EdsFile::parse(eds.as_bytes()).expect("parse");
    assert_eq!(supported_modes(&f, 1), 0b111);
    assert!(!mode_allowed(0b111, 4) && mode_allowed(0b111, 3) && mode_allowed(0, 0));
}

#[test]
fn bad_files_are_errors_not_panics() {
    let id = NodeId::new(1).expect("id");
    assert!(matches!(
        EdsNode::from_bytes(id, b"[1000\n", "x"),
        Err(EdsNodeError::Eds { .. })
    ));
    assert!(matches!(
        EdsNode::from_file(id, std::path::Path::new("/nonexistent/x.eds")),
        Err(EdsNodeError::Io { .. })
    ));
}

/// An SDO download of `v` in the size of the entry the file declares.
fn put(n: &mut EdsNode, index: u16, v: i64) {
    let size = n
        .core
        .od
        .fixed_size(index, 0)
        .unwrap_or_else(|| panic!("0x{index:04X}"));
    let b = v.to_le_bytes();
    download(n, index, 0, &b[..size]).unwrap_or_else(|a| panic!("0x{index:04X} = {v}: {a}"));
}

/// As [`put`], for an object a file may lack or limit lower: skipped then.
fn try_put(n: &mut EdsNode, index: u16, v: i64) {
    if let Some(size) = n.core.od.fixed_size(index, 0) {
        let _ = download(n, index, 0, &v.to_le_bytes()[..size]);
    }
}

fn statusword(n: &mut EdsNode) -> u16 {
    let b = upload(n, 0x6041, 0).expect("0x6041");
    u16::from_le_bytes([b[0], b[1]])
}

/// Runs `ticks` servo periods of 1 ms; returns the truth (pos, vel, acc) of each.
fn run(n: &mut EdsNode, ticks: usize) -> Vec<(f64, f64, f64)> {
    let mut out = Outbox::default();
    (0..ticks)
        .map(|_| {
            out.clear();
            n.tick(0.001, &mut out);
            n.axis().expect("402 axis").truth()
        })
        .collect()
}

fn enable(n: &mut EdsNode) {
    for cw in [0x06, 0x07, 0x0F] {
        put(n, 0x6040, cw);
        run(n, 2);
    }
    assert_eq!(statusword(n) & 0x6F, 0x27, "operation enabled");
}

/// Profile position on the Faulhaber file (PP, PV, HM), from the axis's truth: cruise at
/// 0x6081, ramp at 0x6083 within 2 %, target reached (bit 10) inside 0x6067; then quick
/// stop and disable.
#[test]
fn faulhaber_profile_position_from_truth() {
    let (mut n, _) = vendor("faulhaber", 3);
    put(&mut n, 0x6060, 1);
    // Inside the file's limits (0x6081 <= 30000, 0x6083 / 0x6084 <= 32000).
    put(&mut n, 0x6081, 20_000);
    put(&mut n, 0x6083, 30_000);
    put(&mut n, 0x6084, 30_000);
    put(&mut n, 0x6067, 50);
    enable(&mut n);
    put(&mut n, 0x607A, 60_000);
    put(&mut n, 0x6040, 0x1F);
    let mut truth = run(&mut n, 5);
    assert!(
        statusword(&mut n) & (1 << 12) != 0,
        "set-point acknowledged"
    );
    put(&mut n, 0x6040, 0x0F);
    truth.extend(run(&mut n, 4500));
    let peak = truth.iter().map(|t| t.1).fold(0.0, f64::max);
    assert!((peak - 20_000.0).abs() <= 400.0, "cruise {peak}");
    let i10 = truth.iter().position(|t| t.1 >= 2_000.0).expect("10 %");
    let i90 = truth.iter().position(|t| t.1 >= 18_000.0).expect("90 %");
    let a = (truth[i90].1 - truth[i10].1) / ((i90 - i10) as f64 * 0.001);
    assert!((a - 30_000.0).abs() <= 600.0, "acceleration {a}");
    eprintln!("faulhaber PP truth: cruise {peak:.1} counts/s (20000), acc {a:.1} (30000)");
    let sw = statusword(&mut n);
    assert!(sw & (1 << 10) != 0, "target reached: {sw:04X}");
    let pos = truth.last().expect("ran").0;
    assert!((pos - 60_000.0).abs() <= 50.0, "position {pos}");
    let p = upload(&mut n, 0x6064, 0).expect("0x6064");
    assert!((f64::from(i32::from_le_bytes([p[0], p[1], p[2], p[3]])) - pos).abs() <= 1.0);
    // PV, then quick stop: the truth comes to rest and the drive leaves operation enabled.
    put(&mut n, 0x6060, 3);
    put(&mut n, 0x60FF, 15_000);
    run(&mut n, 800);
    let v = n.axis().expect("axis").truth().1;
    assert!((v - 15_000.0).abs() <= 300.0, "PV velocity {v}");
    put(&mut n, 0x6040, 0x02);
    let t = run(&mut n, 1000);
    assert!(
        t.last().expect("ran").1.abs() < 100.0,
        "at rest after quick stop"
    );
    assert_eq!(
        statusword(&mut n) & 0x4F,
        0x40,
        "switch on disabled after the quick stop"
    );
    enable(&mut n);
    put(&mut n, 0x6040, 0x06);
    run(&mut n, 2);
    assert_eq!(statusword(&mut n) & 0x6F, 0x21, "ready to switch on");
}

/// A following error window 0x6065 / 0x6066 the axis cannot keep faults with 0x8611.
#[test]
fn following_error_faults_with_8611() {
    let (mut n, _) = vendor("maxon", 3);
    put(&mut n, 0x6060, 1);
    put(&mut n, 0x6081, 400_000);
    put(&mut n, 0x6083, 100_000_000);
    put(&mut n, 0x6084, 100_000_000);
    put(&mut n, 0x6065, 10);
    put(&mut n, 0x6085, 1_000_000);
    enable(&mut n);
    put(&mut n, 0x607A, 1_000_000);
    put(&mut n, 0x6040, 0x1F);
    let mut out = Outbox::default();
    let mut emcy = None;
    // The fault reaction ramps down with 0x6085 before Fault.
    for _ in 0..3000 {
        out.clear();
        n.tick(0.001, &mut out);
        emcy = emcy.or_else(|| {
            out.iter()
                .find(|f| f.id() == 0x83)
                .map(|f| f.data().to_vec())
        });
    }
    let sw = statusword(&mut n);
    assert_eq!(sw & 0x4F, 0x08, "fault: {sw:04X}");
    assert!(sw & (1 << 13) != 0, "following error bit");
    assert_eq!(
        emcy.as_deref().map(|d| u16::from_le_bytes([d[0], d[1]])),
        Some(0x8611)
    );
}

/// Halt (controlword bit 8) in profile velocity on the ZeroErr file: the truth decelerates
/// with 0x6084 (within 2 %) to rest, and runs again when the halt is released.
#[test]
fn zeroerr_halt_in_profile_velocity_from_truth() {
    let (mut n, _) = vendor("zeroerr", 3);
    put(&mut n, 0x6060, 3);
    put(&mut n, 0x6083, 40_000);
    put(&mut n, 0x6084, 20_000);
    put(&mut n, 0x606F, 50);
    enable(&mut n);
    put(&mut n, 0x60FF, 20_000);
    run(&mut n, 1000);
    let v = n.axis().expect("axis").truth().1;
    assert!((v - 20_000.0).abs() <= 400.0, "velocity {v}");
    put(&mut n, 0x6040, 0x010F);
    let t = run(&mut n, 1500);
    let i90 = t.iter().position(|x| x.1 <= 18_000.0).expect("90 %");
    let i10 = t.iter().position(|x| x.1 <= 2_000.0).expect("10 %");
    let d = (t[i90].1 - t[i10].1) / ((i10 - i90) as f64 * 0.001);
    eprintln!("zeroerr halt truth: deceleration {d:.1} counts/s² (20000)");
    assert!((d - 20_000.0).abs() <= 400.0, "halt deceleration {d}");
    assert!(t.last().expect("ran").1.abs() < 100.0, "at rest");
    assert!(statusword(&mut n) & (1 << 12) != 0, "speed zero");
    assert_eq!(statusword(&mut n) & 0x6F, 0x27, "still operation enabled");
    put(&mut n, 0x6040, 0x0F);
    run(&mut n, 1000);
    let v = n.axis().expect("axis").truth().1;
    assert!((v - 20_000.0).abs() <= 400.0, "running again: {v}");
}

/// Every statusword the axis publishes decodes to a state (by the CiA 402 table, the same as
/// python canopen's `SW_MASK`, whose miss is its "UNKNOWN"): after every frame and every servo
/// tick, through every transition of the power state machine (each command from each state,
/// with the axis moving so that the quick stop and fault reaction ramps take many ticks and
/// end on their own, halt, following error and fault reset, NMT resets), on every vendor file.
#[test]
fn every_published_statusword_decodes_to_a_state() {
    use rig_canopen::nmt::{encode_nmt, NmtCommand};
    use rig_cia402::PowerState as S;
    // Controlwords: disable voltage, quick stop (two forms), shutdown, switch on, enable
    // operation, halt, new set-point, fault reset (edge and held).
    const CWS: [u16; 10] = [0x00, 0x02, 0x0B, 0x06, 0x07, 0x0F, 0x10F, 0x1F, 0x80, 0x8F];
    let mut seen = std::collections::BTreeSet::new();
    let mut transitions = std::collections::BTreeSet::new();
    for (i, prefix) in FILES.into_iter().enumerate() {
        let (mut n, _) = vendor(prefix, 7);
        // PP (following error possible) on some files, PV on the others.
        let mode: i64 = if i % 2 == 1 && n.supported_modes() & (1 << 2) != 0 {
            3
        } else {
            1
        };
        put(&mut n, 0x6060, mode);
        // Within every file's limits (Faulhaber: 0x6081 <= 30000, 0x6083 <= 32000).
        try_put(&mut n, 0x6081, 20_000);
        try_put(&mut n, 0x6083, 30_000);
        try_put(&mut n, 0x6084, 30_000);
        // Slow: the quick stop ramp runs over many ticks.
        try_put(&mut n, 0x6085, 20_000);
        let check = |n: &mut EdsNode, what: &str| {
            let sw = statusword(n);
            rig_cia402::PowerState::from_statusword(sw)
                .unwrap_or_else(|| panic!("{prefix} {what}: {sw:04X} decodes to no state"))
        };
        let mut last = check(&mut n, "boot");
        // Random walk over the commands, long enough to visit every state often.
        let mut rng = 0x9E37_79B9_7F4A_7C15u64 ^ u64::from(prefix.len() as u8);
        for step in 0..1500 {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            let cw = CWS[(rng % CWS.len() as u64) as usize];
            if mode == 3 {
                try_put(&mut n, 0x60FF, if step % 2 == 0 { 20_000 } else { -20_000 });
            } else {
                try_put(
                    &mut n,
                    0x607A,
                    if step % 2 == 0 { 500_000 } else { -500_000 },
                );
            }
            put(&mut n, 0x6040, i64::from(cw));
            check(&mut n, &format!("after cw {cw:04X}"));
            // A run of ticks of random length: short ones catch the ramps mid-way.
            let ticks = 1 + (rng >> 32) % 400;
            let mut out = Outbox::default();
            for _ in 0..ticks {
                out.clear();
                n.tick(0.001, &mut out);
                let now = check(&mut n, &format!("tick after cw {cw:04X}"));
                if now != last {
                    transitions.insert((format!("{last:?}"), format!("{now:?}")));
                }
                last = now;
                seen.insert(format!("{now:?}"));
            }
            if step % 97 == 0 {
                // A following error: a window the axis cannot keep.
                try_put(&mut n, 0x6065, 1);
            } else if step % 97 == 1 {
                try_put(&mut n, 0x6065, 0x7FFF_FFFF);
            }
            if step % 331 == 0 {
                for cmd in [NmtCommand::ResetCommunication, NmtCommand::ResetNode] {
                    let mut out = Outbox::default();
                    n.on_frame(&encode_nmt(cmd, 7), 0, &mut out);
                    check(&mut n, &format!("after NMT {cmd:?}"));
                    run(&mut n, 1);
                    check(&mut n, &format!("tick after NMT {cmd:?}"));
                }
                // The file's defaults again (a reset restores them).
                put(&mut n, 0x6060, mode);
                try_put(&mut n, 0x6081, 20_000);
                try_put(&mut n, 0x6083, 30_000);
            }
        }
    }
    for s in [
        S::SwitchOnDisabled,
        S::ReadyToSwitchOn,
        S::SwitchedOn,
        S::OperationEnabled,
        S::QuickStopActive,
        S::FaultReactionActive,
        S::Fault,
    ] {
        assert!(seen.contains(&format!("{s:?}")), "never in {s:?}: {seen:?}");
    }
    for (a, b) in [
        ("QuickStopActive", "SwitchOnDisabled"),
        ("OperationEnabled", "QuickStopActive"),
        ("FaultReactionActive", "Fault"),
        ("Fault", "SwitchOnDisabled"),
    ] {
        assert!(
            transitions.contains(&(a.into(), b.into())),
            "{a} -> {b} never taken: {transitions:?}"
        );
    }
}

/// Runs servo ticks of 1 ms until `done(statusword)` or `max` ticks; returns the truth of each.
fn run_until(n: &mut EdsNode, max: usize, done: impl Fn(u16) -> bool) -> Vec<(f64, f64, f64)> {
    let mut out = Outbox::default();
    let mut t = Vec::new();
    for _ in 0..max {
        out.clear();
        n.tick(0.001, &mut out);
        t.push(n.axis().expect("402 axis").truth());
        if done(n.core.od.get_u16(0x6041, 0).expect("0x6041")) {
            break;
        }
    }
    t
}

fn put_sub(n: &mut EdsNode, index: u16, sub: u8, v: i64) {
    let size = n.core.od.fixed_size(index, sub).expect("entry");
    let b = v.to_le_bytes();
    download(n, index, sub, &b[..size]).unwrap_or_else(|a| panic!("0x{index:04X}sub{sub}: {a}"));
}

/// Homing on the Faulhaber file (claims HM) from the plant's truth: each method ends with the
/// axis at the emulated switch edge or index pulse it homes on, 0x6064 = 0x607C there,
/// statusword bits 10 and 12 set and 13 clear; the search runs at 0x6099:1 (within 2 %), and
/// the limit-switch methods reach their switch (0x60FD shows it).
#[test]
fn faulhaber_homing_finds_the_switch_or_index_from_truth() {
    const HOME_OFFSET: i64 = 1234;
    for method in [1i64, 2, 17, 18, 33, 34, 35, 3, 4, 19, 20] {
        let (mut n, _) = vendor("faulhaber", 3);
        let sw = *n.axis().expect("axis").switches();
        // Independent of the generator: the edges and pulses of the emulated switches.
        let index_above = |p: f64| {
            sw.index_phase + sw.index_period * ((p - sw.index_phase) / sw.index_period).ceil()
        };
        let index_below = |p: f64| {
            sw.index_phase + sw.index_period * ((p - sw.index_phase) / sw.index_period).floor()
        };
        let want = match method {
            1 => index_above(sw.negative_limit),
            2 => index_below(sw.positive_limit),
            17 => sw.negative_limit,
            18 => sw.positive_limit,
            33 => index_below(0.0),
            34 => index_above(0.0),
            // The positive home switch: the index below / above its edge, or the edge.
            3 => index_below(sw.home_low),
            4 => index_above(sw.home_low),
            19 | 20 => sw.home_low,
            _ => 0.0,
        };
        put(&mut n, 0x6060, 6);
        put(&mut n, 0x6098, method);
        put_sub(&mut n, 0x6099, 1, 4000);
        put_sub(&mut n, 0x6099, 2, 1000);
        put(&mut n, 0x609A, 20_000);
        put(&mut n, 0x607C, HOME_OFFSET);
        enable(&mut n);
        put(&mut n, 0x6040, 0x1F);
        let mut di_seen = 0u32;
        let mut t = Vec::new();
        for _ in 0..200 {
            t.extend(run_until(&mut n, 100, |s| s & 0x3400 == 0x1400));
            if let Ok(Value::U32(d)) = n.core.od.get_value_any(0x60FD, 0) {
                di_seen |= d & 7;
            }
            if statusword(&mut n) & 0x3400 == 0x1400 {
                break;
            }
        }
        let s = statusword(&mut n);
        assert_eq!(s & 0x3400, 0x1400, "method {method}: homed ({s:04X})");
        let (pos, _, _) = *t.last().expect("ran");
        assert!(
            (pos - want).abs() <= 5.0,
            "method {method}: at {pos:.1}, home {want}"
        );
        let p = upload(&mut n, 0x6064, 0).expect("0x6064");
        let p = i32::from_le_bytes([p[0], p[1], p[2], p[3]]);
        assert!(
            (i64::from(p) - HOME_OFFSET).abs() <= 5,
            "method {method}: 0x6064 {p}"
        );
        let (lo, hi) = t
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), x| (l.min(x.0), h.max(x.0)));
        match method {
            1 | 17 => {
                assert!(lo <= sw.negative_limit, "method {method}: reached {lo}");
                assert_eq!(di_seen & 1, 1, "0x60FD bit 0 seen");
            }
            2 | 18 => {
                assert!(hi >= sw.positive_limit, "method {method}: reached {hi}");
                assert_eq!(di_seen & 2, 2, "0x60FD bit 1 seen");
            }
            3 | 4 | 19 | 20 => {
                assert!(hi >= sw.home_low, "method {method}: reached {hi}");
                assert_eq!(di_seen & 4, 4, "0x60FD bit 2 (home switch) seen");
                assert!(hi < sw.positive_limit, "not on to the limit: {hi}");
            }
            _ => {}
        }
        // Mean search speed: from 100 ms after first at 98 % of it (the servo's overshoot
        // settled) until the switch (or the index) is hit.
        // 4 / 20 start below the positive home switch: straight into the slow approach.
        let speed = if matches!(method, 33 | 34 | 4 | 20) {
            1000.0
        } else {
            4000.0
        };
        let mut cruise = f64::NAN;
        if method != 35 {
            let i0 = t
                .iter()
                .position(|x| x.1.abs() >= 0.98 * speed)
                .expect("search speed reached")
                + 100;
            let hit = |x: &(f64, f64, f64)| match method {
                1 | 17 => x.0 <= sw.negative_limit,
                2 | 18 => x.0 >= sw.positive_limit,
                3 | 4 | 19 | 20 => x.0 >= sw.home_low,
                33 => x.0 <= want,
                _ => x.0 >= want,
            };
            let i1 = i0 + t[i0..].iter().position(hit).expect("switch or index hit");
            cruise = (t[i1].0 - t[i0].0).abs() / ((i1 - i0) as f64 * 0.001);
            assert!(
                (cruise - speed).abs() <= 0.02 * speed,
                "method {method}: search speed {cruise:.1} ({speed})"
            );
        }
        eprintln!("faulhaber homing {method}: home at {pos:.2} (switch/index {want}), search speed {cruise:.1} ({speed})");
    }
}

/// Homing methods 7..14 and 23..30 on the Faulhaber file from the plant's truth, with the
/// home switch a cam placed above, around and below the start (so each method starts on each
/// side of it): the home found is the edge or index pulse CiA 402-2's figure names for the
/// method (exact counts: 0x607C minus the published offset; the axis at rest within 5 counts
/// of it), the axis reverses at the limit switch of the method's initial direction exactly
/// when it starts on the side away from the cam (turning point past the switch, within the
/// braking distance), the switch search runs at 0x6099:1 and accelerates at 0x609A (both
/// within 2 %, measured on the first ramp and cruise), the last approach at 0x6099:2.
#[test]
fn faulhaber_cam_homing_reverses_at_the_limit_from_truth() {
    const HOME_OFFSET: i64 = -321;
    let (fast, slow, acc) = (6000.0, 1000.0, 10_000.0);
    for method in (7i64..=14).chain(23..=30) {
        // (cam in revolutions, the start's side: -1 below, 0 on, 1 above)
        for (cam, side) in [((0.9, 1.2), -1), ((-0.4, 0.6), 0), ((-1.2, -0.9), 1)] {
            let (mut n, _) = vendor("faulhaber", 3);
            let base = *n.axis().expect("axis").switches();
            let cpr = base.index_period;
            let sw = crate::homing::Switches {
                home_low: cam.0 * cpr,
                home_high: cam.1 * cpr,
                ..base
            };
            n.axis_mut().expect("axis").set_switches(sw);
            let above = |p: f64| {
                sw.index_phase + sw.index_period * ((p - sw.index_phase) / sw.index_period).ceil()
            };
            let below = |p: f64| {
                sw.index_phase + sw.index_period * ((p - sw.index_phase) / sw.index_period).floor()
            };
            // CiA 402-2: the edge, the side of it the home lies on, the initial direction.
            let m = (method - 7) % 16;
            let edge = if matches!(m, 0 | 1 | 6 | 7) {
                sw.home_low
            } else {
                sw.home_high
            };
            let home_above = matches!(m, 1 | 3 | 4 | 6);
            let initial = if m < 4 { 1.0 } else { -1.0 };
            let want = match (method <= 14, home_above) {
                (false, _) => edge,
                (true, true) => above(edge),
                (true, false) => below(edge),
            };
            put(&mut n, 0x6060, 6);
            put(&mut n, 0x6098, method);
            put_sub(&mut n, 0x6099, 1, fast as i64);
            put_sub(&mut n, 0x6099, 2, slow as i64);
            put(&mut n, 0x609A, acc as i64);
            put(&mut n, 0x607C, HOME_OFFSET);
            enable(&mut n);
            put(&mut n, 0x6040, 0x1F);
            let t = run_until(&mut n, 30_000, |s| s & 0x3400 == 0x1400);
            let at = format!("method {method}, cam {cam:?}");
            let s = statusword(&mut n);
            assert_eq!(s & 0x3400, 0x1400, "{at}: homed ({s:04X})");
            let found = HOME_OFFSET as f64 - n.axis().expect("axis").position_offset();
            assert_eq!(found, want, "{at}: home");
            let (pos, _, _) = *t.last().expect("ran");
            assert!((pos - want).abs() <= 5.0, "{at}: at {pos:.1}, home {want}");
            let (lo, hi) = t
                .iter()
                .fold((f64::MAX, f64::MIN), |(l, h), x| (l.min(x.0), h.max(x.0)));
            let away = (initial > 0.0 && side > 0) || (initial < 0.0 && side < 0);
            let (turn, limit, other) = if initial > 0.0 {
                (hi, sw.positive_limit, lo > sw.negative_limit)
            } else {
                (-lo, -sw.negative_limit, hi < sw.positive_limit)
            };
            assert!(other, "{at}: at the other limit switch ({lo:.0}, {hi:.0})");
            // v²/2a at the search speed, plus the servo's lag.
            let braking = fast * fast / (2.0 * acc) + 50.0;
            if away {
                assert!(
                    turn >= limit && turn <= limit + braking,
                    "{at}: reversed at {turn:.0} (switch at {limit}, braking {braking})"
                );
            } else {
                assert!(turn < limit, "{at}: no limit needed, reached {turn:.0}");
            }
            if side != 0 {
                // Off the cam the search starts at 0x6099:1: the acceleration from 50 % to 90 %
                // of it (before 50 % the servo still settles from breaking away from static
                // friction: ±15 % about 0x609A), then the mean speed over 100 ms from 100 ms
                // after reaching 98 %.
                let i50 = t
                    .iter()
                    .position(|x| x.1.abs() >= 0.5 * fast)
                    .expect("50 %");
                let i90 = t
                    .iter()
                    .position(|x| x.1.abs() >= 0.9 * fast)
                    .expect("90 %");
                let a = (t[i90].1 - t[i50].1).abs() / ((i90 - i50) as f64 * 0.001);
                assert!((a - acc).abs() <= 0.02 * acc, "{at}: acceleration {a:.0}");
                let i0 = t
                    .iter()
                    .position(|x| x.1.abs() >= 0.98 * fast)
                    .expect("98 %")
                    + 100;
                let v = (t[i0 + 100].0 - t[i0].0).abs() / 0.1;
                assert!((v - fast).abs() <= 0.02 * fast, "{at}: search speed {v:.1}");
                assert!(t[i0].1 * initial > 0.0, "{at}: first moves in {initial}");
            }
            // The last crossing of the edge: in the method's direction at 0x6099:2.
            let k = t
                .windows(2)
                .rposition(|w| (w[0].0 < edge) != (w[1].0 < edge))
                .unwrap_or_else(|| panic!("{at}: edge never crossed"));
            let v = t[k + 1].1;
            let last = if matches!(m, 1 | 3 | 4 | 6) {
                1.0
            } else {
                -1.0
            };
            assert!(v * last > 0.0, "{at}: last crossing at {v:.1}");
            assert!(
                (v.abs() - slow).abs() <= 0.02 * slow,
                "{at}: zero search {v:.1}"
            );
            eprintln!("faulhaber homing {method} cam {cam:?}: home {found} (want {want}), at {pos:.1}, turned at {turn:.0}");
        }
    }
}

/// The sin² ramp (0x6086 = 1) on the maxon file (0x6086 without limits: the types the plant
/// models are claimed) from the plant's truth: profile position peaks at 0x6083 / 0x6084 and
/// cruises at 0x6081 (within 2 %), the jerk stays within the sin² bound 2·a² / v once moving
/// (5 % for the servo; a linear ramp of the same move exceeds it tenfold), the target is
/// reached inside 0x6067; profile velocity peaks at 0x6083. ZeroErr's file limits 0x6086 to
/// 0 and Faulhaber's has none: there 1 is refused; 2 and 3 (not modelled) are refused on
/// maxon's.
#[test]
fn maxon_sin2_ramps_from_truth() {
    let (v, a, d) = (20_000.0, 40_000.0, 30_000.0);
    let pp = |shape: i64| {
        let (mut n, _) = vendor("maxon", 3);
        put(&mut n, 0x6060, 1);
        put(&mut n, 0x6086, shape);
        put(&mut n, 0x6081, v as i64);
        put(&mut n, 0x6083, a as i64);
        put(&mut n, 0x6084, d as i64);
        put(&mut n, 0x6067, 20);
        enable(&mut n);
        put(&mut n, 0x607A, 50_000);
        put(&mut n, 0x6040, 0x1F);
        let mut t = run(&mut n, 5);
        put(&mut n, 0x6040, 0x0F);
        t.extend(run(&mut n, 4000));
        let sw = statusword(&mut n);
        (t, sw, n)
    };
    let jerk = |t: &[(f64, f64, f64)]| {
        t.windows(2)
            .filter(|w| w[0].1.abs() >= 0.05 * v && w[1].1.abs() >= 0.05 * v)
            .fold(0.0f64, |m, w| m.max(((w[1].2 - w[0].2) / 0.001).abs()))
    };
    let (t, sw, mut n) = pp(1);
    let acc = t.iter().map(|x| x.2).fold(0.0, f64::max);
    let dec = -t.iter().map(|x| x.2).fold(0.0, f64::min);
    let cruise = t.iter().map(|x| x.1).fold(0.0, f64::max);
    let j = jerk(&t);
    let bound = 2.0 * a * a / v;
    eprintln!(
        "maxon sin2 PP truth: acc {acc:.0} ({a}), dec {dec:.0} ({d}), cruise {cruise:.0} ({v}), jerk {j:.0} (bound {bound})"
    );
    assert!((acc - a).abs() <= 0.02 * a, "peak acceleration {acc}");
    assert!((dec - d).abs() <= 0.02 * d, "peak deceleration {dec}");
    assert!((cruise - v).abs() <= 0.02 * v, "cruise {cruise}");
    assert!(j <= 1.05 * bound, "jerk {j} (bound {bound})");
    assert_ne!(sw & (1 << 10), 0, "target reached: {sw:04X}");
    let pos = t.last().expect("ran").0;
    assert!((pos - 50_000.0).abs() <= 20.0, "at {pos}");
    let (t, _, _) = pp(0);
    let j_linear = jerk(&t);
    assert!(j_linear > 10.0 * bound, "linear ramp jerk {j_linear}");
    // Profile velocity, sin²: the peak acceleration.
    put(&mut n, 0x6060, 3);
    put(&mut n, 0x60FF, 20_000);
    let t = run(&mut n, 1500);
    let acc = t.iter().map(|x| x.2).fold(0.0, f64::max);
    let vel = t.last().expect("ran").1;
    eprintln!("maxon sin2 PV truth: acc {acc:.0} ({a}), velocity {vel:.0} (20000)");
    assert!((acc - a).abs() <= 0.02 * a, "PV peak acceleration {acc}");
    assert!((vel - 20_000.0).abs() <= 400.0, "PV velocity {vel}");
    for shape in [2u8, 3] {
        assert_eq!(
            download(&mut n, 0x6086, 0, &[shape, 0]),
            Err(SdoAbort::VALUE_RANGE),
            "maxon: type {shape}"
        );
    }
    let (mut z, _) = vendor("zeroerr", 3);
    assert!(
        download(&mut z, 0x6086, 0, &[1, 0]).is_err(),
        "zeroerr: 0x6086 is 0..0"
    );
    let (mut f, _) = vendor("faulhaber", 3);
    assert!(
        download(&mut f, 0x6086, 0, &[1, 0]).is_err(),
        "faulhaber: no 0x6086"
    );
}

/// Profile torque on the ZeroErr file (claims TQ) from the plant's truth: the motor torque
/// ramps to 0x6071 at 0x6087 (within 2 %), bit 10 once there; halt ramps it back to zero.
#[test]
fn zeroerr_profile_torque_slope_from_truth() {
    let (mut n, _) = vendor("zeroerr", 3);
    put(&mut n, 0x6060, 4);
    // 0x6076 is read-only and 0 in the file: the documented default rated torque.
    assert_eq!(upload(&mut n, 0x6076, 0).expect("0x6076"), vec![0; 4]);
    let rated = crate::eds_axis::DEFAULT_RATED_TORQUE_NM;
    put(&mut n, 0x6087, 400); // ‰/s
    enable(&mut n);
    put(&mut n, 0x6071, 200); // 20 % of rated
    let mut out = Outbox::default();
    let mut tq = Vec::new();
    for _ in 0..800 {
        out.clear();
        n.tick(0.001, &mut out);
        tq.push(n.axis().expect("axis").motor_torque_nm());
    }
    let goal = 0.2 * rated;
    let i10 = tq.iter().position(|t| *t >= 0.1 * goal).expect("10 %");
    let i90 = tq.iter().position(|t| *t >= 0.9 * goal).expect("90 %");
    // ‰ of the rated torque per second.
    let slope = (tq[i90] - tq[i10]) / ((i90 - i10) as f64 * 0.001) / rated * 1000.0;
    eprintln!("zeroerr torque slope truth: {slope:.2} ‰/s (400)");
    assert!((slope - 400.0).abs() <= 8.0, "slope {slope}");
    let last = *tq.last().expect("ran");
    assert!((last - goal).abs() <= 0.01 * goal, "torque {last}");
    assert!(statusword(&mut n) & (1 << 10) != 0, "target reached");
    let a = upload(&mut n, 0x6077, 0).expect("0x6077");
    let a = i16::from_le_bytes([a[0], a[1]]);
    assert!((i32::from(a) - 200).abs() <= 4, "0x6077 {a}");
    // Halt: back to zero torque at the slope.
    put(&mut n, 0x6040, 0x010F);
    let t = run(&mut n, 600);
    let _ = t;
    let now = n.axis().expect("axis").motor_torque_nm();
    assert!(now.abs() <= 1e-9, "halted torque {now}");
    assert_eq!(statusword(&mut n) & 0x6F, 0x27, "still operation enabled");
}

/// Cyclic synchronous torque on the ZeroErr file, from the truth: the motor torque is
/// 0x6071 (+ 0x60B2) ‰ of the rated torque at once and while held, clamped to 0x6072, and
/// follows a new value in the next period.
#[test]
fn zeroerr_cyclic_synchronous_torque_from_truth() {
    let (mut n, _) = vendor("zeroerr", 3);
    put(&mut n, 0x6060, 10);
    let rated = crate::eds_axis::DEFAULT_RATED_TORQUE_NM;
    enable(&mut n);
    put(&mut n, 0x6071, 150);
    run(&mut n, 2);
    let tq = n.axis().expect("axis").motor_torque_nm();
    assert!(
        (tq - 0.15 * rated).abs() <= 0.02 * 0.15 * rated,
        "torque {tq}"
    );
    // Held over periods (not a pulse): the default axis' static friction may keep it still.
    run(&mut n, 200);
    let tq = n.axis().expect("axis").motor_torque_nm();
    assert!(
        (tq - 0.15 * rated).abs() <= 0.02 * 0.15 * rated,
        "torque {tq}"
    );
    put(&mut n, 0x6071, -100);
    run(&mut n, 1);
    let tq = n.axis().expect("axis").motor_torque_nm();
    assert!(
        (tq + 0.1 * rated).abs() <= 0.02 * 0.1 * rated,
        "torque {tq}"
    );
    try_put(&mut n, 0x6072, 50);
    if n.core.od.fixed_size(0x6072, 0).is_some()
        && upload(&mut n, 0x6072, 0).is_ok_and(|b| b[0] == 50)
    {
        run(&mut n, 1);
        let tq = n.axis().expect("axis").motor_torque_nm();
        assert!(
            (tq + 0.05 * rated).abs() <= 0.02 * 0.05 * rated,
            "clamped torque {tq}"
        );
    }
    assert_eq!(statusword(&mut n) & 0x6F, 0x27, "still operation enabled");
}

// ---- Quirk profiles (crate::quirks) ----

fn quirky(prefix: &str, id: u8, json: &str) -> EdsNode {
    let (n, _) = vendor(prefix, id);
    let q = crate::quirks::Quirks::from_json(json, "test.json").unwrap_or_else(|e| panic!("{e}"));
    let mut n = n.with_quirks(q).unwrap_or_else(|e| panic!("{e}"));
    n.boot(0, &mut Outbox::default());
    n
}

fn sdo_request(id: u8, index: u16, sub: u8) -> CanFrame {
    let [lo, hi] = index.to_le_bytes();
    CanFrame::new(0x600 + u16::from(id), &[0x40, lo, hi, sub, 0, 0, 0, 0]).expect("frame")
}

fn ids(out: &Outbox) -> Vec<u32> {
    out.iter().map(|f| f.id()).collect()
}

/// Runs 1 ms ticks; returns the EMCY codes the node sent.
fn run_emcy(n: &mut EdsNode, ticks: usize) -> Vec<u16> {
    let emcy = 0x80 + u32::from(n.core.id().get());
    let mut out = Outbox::default();
    let mut codes = Vec::new();
    for _ in 0..ticks {
        out.clear();
        n.tick(0.001, &mut out);
        codes.extend(
            out.iter()
                .filter(|f| f.id() == emcy)
                .map(|f| u16::from_le_bytes([f.data()[0], f.data()[1]])),
        );
    }
    codes
}

fn state_bits(n: &mut EdsNode) -> u16 {
    statusword(n) & 0x6F
}
const SWITCH_ON_DISABLED: u16 = 0x40;
const OPERATION_ENABLED: u16 = 0x27;

#[test]
fn boot_delay_keeps_the_node_silent_then_boots() {
    let (n, _) = vendor("faulhaber", 7);
    let q = crate::quirks::Quirks::from_json(r#"{"boot_delay_ms": 500}"#, "q").expect("q");
    let mut n = n.with_quirks(q).expect("objects");
    let mut out = Outbox::default();
    n.boot(1_000, &mut out);
    assert!(out.is_empty(), "no boot-up yet: {:?}", ids(&out));
    n.on_frame(&sdo_request(7, 0x1000, 0), 200_000, &mut out);
    n.poll(400_000, &mut out);
    assert!(out.is_empty(), "silent while booting: {:?}", ids(&out));
    n.poll(501_000, &mut out);
    assert_eq!(ids(&out), [0x707], "boot-up at 500 ms");
    assert_eq!(out.iter().next().map(|f| f.data().to_vec()), Some(vec![0]));
    out.clear();
    n.on_frame(&sdo_request(7, 0x1000, 0), 502_000, &mut out);
    assert_eq!(ids(&out), [0x587], "answers once booted");
    // An application reset boots late again.
    out.clear();
    let reset = CanFrame::new(0, &[0x81, 7]).expect("frame");
    n.on_frame(&reset, 600_000, &mut out);
    n.poll(900_000, &mut out);
    assert!(out.is_empty(), "{:?}", ids(&out));
    n.poll(1_100_000, &mut out);
    assert_eq!(ids(&out), [0x707]);
}

#[test]
fn late_boot_up_serves_sdo_before_the_boot_up_message() {
    let (n, _) = vendor("maxon", 8);
    let q = crate::quirks::Quirks::from_json(r#"{"late_boot_up_ms": 800}"#, "q").expect("q");
    let mut n = n.with_quirks(q).expect("objects");
    let mut out = Outbox::default();
    n.boot(0, &mut out);
    assert!(!ids(&out).contains(&0x708), "{:?}", ids(&out));
    out.clear();
    n.on_frame(&sdo_request(8, 0x1000, 0), 10_000, &mut out);
    assert_eq!(ids(&out), [0x588], "SDO served before the boot-up");
    out.clear();
    n.poll(799_000, &mut out);
    assert!(!ids(&out).contains(&0x708));
    n.poll(800_000, &mut out);
    assert!(ids(&out).contains(&0x708), "{:?}", ids(&out));
}

#[test]
fn sdo_responses_come_after_the_delay() {
    let mut n = quirky("zeroerr", 9, r#"{"sdo_response_delay_ms": 5}"#);
    let mut out = Outbox::default();
    n.on_frame(&sdo_request(9, 0x1000, 0), 100_000, &mut out);
    n.poll(104_999, &mut out);
    assert!(out.is_empty(), "{:?}", ids(&out));
    n.release(105_000, &mut out);
    assert_eq!(ids(&out), [0x589]);
    assert_eq!(
        out.iter().next().map(|f| f.data()[0]),
        Some(0x43),
        "expedited upload"
    );
}

#[test]
fn required_objects_keep_switch_on_disabled_until_written() {
    let mut n = quirky(
        "maxon",
        3,
        r#"{"required_before_enable": [{"index": "0x3001", "sub": 1}, {"index": "0x3001", "sub": 5}],
            "enable_refused_emcy": "0xFF01"}"#,
    );
    put(&mut n, 0x6040, 0x06);
    let emcy = run_emcy(&mut n, 20);
    assert_eq!(state_bits(&mut n), SWITCH_ON_DISABLED, "shutdown refused");
    assert_eq!(emcy, [0xFF01], "one EMCY per refused attempt");
    assert_eq!(
        n.axis().expect("axis").enable_block(&n.core.od),
        Some(crate::eds_axis::EnableBlock::NotWritten(0x3001, 1))
    );
    put_sub(&mut n, 0x3001, 1, 4000);
    run(&mut n, 5);
    assert_eq!(
        state_bits(&mut n),
        SWITCH_ON_DISABLED,
        "0x3001:5 still missing"
    );
    put_sub(&mut n, 0x3001, 5, 30);
    // The held shutdown goes through once the gate opens.
    run(&mut n, 2);
    assert_eq!(state_bits(&mut n), 0x21, "ready to switch on");
    enable(&mut n);
    // After an application reset they must be written again.
    let reset = CanFrame::new(0, &[0x81, 3]).expect("frame");
    n.on_frame(&reset, 0, &mut Outbox::default());
    run(&mut n, 2);
    put(&mut n, 0x6040, 0x06);
    run(&mut n, 5);
    assert_eq!(state_bits(&mut n), SWITCH_ON_DISABLED);
}

#[test]
fn switch_on_disabled_until_a_manufacturer_object_is_set() {
    let mut n = quirky(
        "faulhaber",
        3,
        r#"{"switch_on_disabled_until": [{"index": "0x2DFF", "value": 1}]}"#,
    );
    put(&mut n, 0x6040, 0x06);
    let emcy = run_emcy(&mut n, 10);
    assert!(emcy.is_empty(), "no refusal EMCY configured: {emcy:?}");
    assert_eq!(state_bits(&mut n), SWITCH_ON_DISABLED);
    put(&mut n, 0x2DFF, 2);
    run(&mut n, 5);
    assert_eq!(state_bits(&mut n), SWITCH_ON_DISABLED, "2 is not the value");
    put(&mut n, 0x2DFF, 1);
    put(&mut n, 0x6040, 0x00);
    run(&mut n, 2);
    enable(&mut n);
}

#[test]
fn a_mode_change_is_refused_while_halt_is_set() {
    let mut n = quirky("faulhaber", 3, r#"{"halt_blocks_mode_change": true}"#);
    put(&mut n, 0x6060, 3);
    enable(&mut n);
    put(&mut n, 0x6040, 0x10F);
    run(&mut n, 2);
    let size = n.core.od.fixed_size(0x6060, 0).expect("0x6060");
    assert_eq!(
        download(&mut n, 0x6060, 0, &1i64.to_le_bytes()[..size]),
        Err(SdoAbort::DEVICE_STATE)
    );
    assert_eq!(upload(&mut n, 0x6061, 0), Ok(vec![3]), "mode kept");
    put(&mut n, 0x6040, 0x0F);
    put(&mut n, 0x6060, 1);
    assert_eq!(upload(&mut n, 0x6061, 0), Ok(vec![1]));
    // Without the quirk the same write is taken.
    let (mut plain, _) = vendor("faulhaber", 4);
    put(&mut plain, 0x6060, 3);
    enable(&mut plain);
    put(&mut plain, 0x6040, 0x10F);
    put(&mut plain, 0x6060, 1);
    assert_eq!(upload(&mut plain, 0x6061, 0), Ok(vec![1]));
}

/// STO input on a manufacturer object's bit: enable refused while low (warning bit 7, the
/// refusal EMCY), enabled once high; dropping it while enabled faults with its code, from
/// the truth the motor torque goes to 0.
#[test]
fn sto_low_refuses_enable_and_faults_an_enabled_drive() {
    let mut n = quirky(
        "faulhaber",
        3,
        r#"{"sto": {"index": "0x2DFF", "bit": 0, "emcy_code": "0xFF10"},
            "enable_refused_emcy": "0xFF10"}"#,
    );
    put(&mut n, 0x6060, 3);
    put(&mut n, 0x6083, 20_000);
    put(&mut n, 0x6084, 20_000);
    put(&mut n, 0x6040, 0x06);
    let emcy = run_emcy(&mut n, 10);
    let sw = statusword(&mut n);
    assert_eq!(sw & 0x6F, SWITCH_ON_DISABLED, "{sw:04X}");
    assert!(sw & 0x80 != 0, "warning while STO is low: {sw:04X}");
    assert_eq!(emcy, [0xFF10]);
    put(&mut n, 0x2DFF, 1);
    run(&mut n, 2);
    assert_eq!(state_bits(&mut n), 0x21);
    assert_eq!(statusword(&mut n) & 0x80, 0, "no warning once high");
    enable(&mut n);
    put(&mut n, 0x60FF, 5_000);
    run(&mut n, 500);
    assert!(n.axis().expect("axis").truth().1 > 4_000.0, "moving");
    put(&mut n, 0x2DFF, 0);
    let emcy = run_emcy(&mut n, 1);
    assert_eq!(emcy, [0xFF10], "STO fault EMCY");
    let torque = n.axis().expect("axis").motor_torque_nm();
    assert_eq!(torque, 0.0, "torque off at once (coasting)");
    let emcy = run_emcy(&mut n, 3000);
    assert!(emcy.is_empty(), "{emcy:?}");
    assert_eq!(state_bits(&mut n) & 0x4F, 0x08, "fault");
    // The file has no 0x603F: the code is the state machine's.
    assert_eq!(n.axis().expect("axis").cia402().fault_code(), 0xFF10);
}

#[test]
fn vendor_following_error_code() {
    let mut n = quirky("maxon", 3, r#"{"following_error_emcy": "0x8611"}"#);
    let mut m = quirky("maxon", 3, r#"{"following_error_emcy": "0xFF20"}"#);
    for (n, want) in [(&mut n, 0x8611), (&mut m, 0xFF20)] {
        put(n, 0x6060, 1);
        put(n, 0x6081, 400_000);
        put(n, 0x6083, 100_000_000);
        put(n, 0x6084, 100_000_000);
        put(n, 0x6065, 10);
        put(n, 0x6085, 1_000_000);
        enable(n);
        put(n, 0x607A, 1_000_000);
        put(n, 0x6040, 0x1F);
        let emcy = run_emcy(n, 3000);
        assert_eq!(emcy, [want]);
        assert_eq!(upload(n, 0x603F, 0), Ok(u16::to_le_bytes(want).to_vec()));
    }
}

/// A drive that needs 10 ms between transitions: with "ignore", a master stepping every
/// 2 ms stalls (its commands are dropped); one that waits 12 ms per step gets through. With
/// "defer" the quick master gets through, but only after the delays.
#[test]
fn enable_steps_need_their_delay() {
    let ignore = r#"{"transition_delay_ms": 10, "early_command": "ignore"}"#;
    let mut n = quirky("faulhaber", 3, ignore);
    for cw in [0x06, 0x07, 0x0F] {
        put(&mut n, 0x6040, cw);
        run(&mut n, 2);
    }
    run(&mut n, 50);
    assert_ne!(state_bits(&mut n), OPERATION_ENABLED, "too quick: dropped");
    let mut n = quirky("faulhaber", 3, ignore);
    for cw in [0x06, 0x07, 0x0F] {
        put(&mut n, 0x6040, cw);
        run(&mut n, 12);
    }
    assert_eq!(state_bits(&mut n), OPERATION_ENABLED);
    let mut n = quirky("faulhaber", 3, r#"{"transition_delay_ms": 10}"#);
    let mut enabled_at = None;
    put(&mut n, 0x6040, 0x06);
    run(&mut n, 2);
    put(&mut n, 0x6040, 0x0F);
    for t in 0..100 {
        run(&mut n, 1);
        if state_bits(&mut n) == OPERATION_ENABLED {
            enabled_at = Some(t);
            break;
        }
    }
    let t = enabled_at.expect("deferred commands get through");
    assert!(t >= 8, "not before the delay: {t} ms");
}

#[test]
fn profile_position_needs_homing_first() {
    let mut n = quirky("faulhaber", 3, r#"{"homing_required_for_pp": true}"#);
    put(&mut n, 0x6060, 1);
    put(&mut n, 0x6081, 20_000);
    put(&mut n, 0x6083, 30_000);
    put(&mut n, 0x6084, 30_000);
    enable(&mut n);
    put(&mut n, 0x607A, 10_000);
    put(&mut n, 0x6040, 0x1F);
    let t = run(&mut n, 200);
    assert_eq!(
        statusword(&mut n) & (1 << 12),
        0,
        "set-point not acknowledged"
    );
    assert!(t.iter().all(|t| t.0.abs() < 5.0), "no motion before homing");
    put(&mut n, 0x6040, 0x0F);
    put(&mut n, 0x6060, 6);
    put(&mut n, 0x6098, 35);
    put(&mut n, 0x6040, 0x1F);
    run_until(&mut n, 2000, |s| s & 0x3400 == 0x1400);
    assert!(n.axis().expect("axis").homed());
    put(&mut n, 0x6040, 0x0F);
    put(&mut n, 0x6060, 1);
    put(&mut n, 0x6040, 0x1F);
    run(&mut n, 5);
    assert!(
        statusword(&mut n) & (1 << 12) != 0,
        "acknowledged after homing"
    );
    put(&mut n, 0x6040, 0x0F);
    run(&mut n, 3000);
    let p = n.axis().expect("axis").truth().0 + n.axis().expect("axis").position_offset();
    assert!((p - 10_000.0).abs() < 20.0, "at the target: {p}");
}

#[test]
fn a_profile_naming_a_missing_object_is_refused() {
    let (n, _) = vendor("faulhaber", 3);
    let q = crate::quirks::Quirks::from_json(
        r#"{"required_before_enable": [{"index": "0x5FFF"}]}"#,
        "q",
    )
    .expect("q");
    let e = n.with_quirks(q).expect_err("missing object").to_string();
    assert!(e.contains("0x5FFFsub0"), "{e}");
}

/// Interpolated position (mode 7, linear) on the Technosoft file (claims IP), from the
/// axis's truth: set-points 0x60C1:1 every 0x60C2 = 10 ms on a 5000 counts/s ramp are
/// followed linearly (truth velocity within 2 %, position within 30 counts of the line
/// between set-points), bit 12 "ip mode active" while bit 4 is set; a sub-mode other than
/// linear is refused; without bit 4 the axis holds.
#[test]
fn technosoft_interpolated_position_from_truth() {
    let (mut n, _) = vendor("technosoft", 3);
    assert_eq!(
        download(&mut n, 0x60C0, 0, &[0xFF, 0xFF]),
        Err(SdoAbort::VALUE_RANGE)
    );
    download(&mut n, 0x60C0, 0, &[0, 0]).expect("linear");
    put(&mut n, 0x6060, 7);
    put_sub(&mut n, 0x60C2, 1, 10);
    put_sub(&mut n, 0x60C2, 2, -3);
    // The file has no 0x6084: 0x6083 decelerates too.
    put(&mut n, 0x6083, 100_000);
    enable(&mut n);
    put_sub(&mut n, 0x60C1, 1, 0);
    put(&mut n, 0x6040, 0x1F);
    run(&mut n, 2);
    assert!(statusword(&mut n) & (1 << 12) != 0, "ip mode active");
    const V: f64 = 5000.0;
    let mut truth = Vec::new();
    for k in 1..=100i64 {
        put_sub(&mut n, 0x60C1, 1, k * 50);
        for t in run(&mut n, 10) {
            truth.push(t);
        }
    }
    // The path between set-points is the line at V (the servo lags a little).
    let lag = truth
        .iter()
        .enumerate()
        .skip(100)
        .map(|(i, t)| ((i + 1) as f64 * 1e-3 * V - t.0).abs())
        .fold(0.0, f64::max);
    assert!(lag < 30.0, "off the line by {lag}");
    let mid = &truth[200..900];
    let v = (mid[mid.len() - 1].0 - mid[0].0) / ((mid.len() - 1) as f64 * 1e-3);
    assert!((v - V).abs() <= 0.02 * V, "velocity {v}");
    let vmax = mid.iter().map(|t| t.1).fold(0.0, f64::max);
    assert!(vmax <= 1.1 * V, "no overshoot in velocity: {vmax}");
    println!("IP (technosoft): velocity {v:.1} of {V}, max lag {lag:.2} counts");
    run(&mut n, 300);
    let end = n.axis().expect("axis").truth().0;
    assert!(
        (end - 5000.0).abs() < 10.0,
        "holds the last set-point: {end}"
    );
    put(&mut n, 0x6040, 0x0F);
    put_sub(&mut n, 0x60C1, 1, 20_000);
    run(&mut n, 300);
    assert_eq!(statusword(&mut n) & (1 << 12), 0, "bit 4 clear: not active");
    let end = n.axis().expect("axis").truth().0;
    assert!((end - 5000.0).abs() < 10.0, "no move without bit 4: {end}");
}

fn get_i64(n: &mut EdsNode, index: u16) -> i64 {
    let b = upload(n, index, 0).expect("upload");
    let mut v = [0u8; 8];
    v[..b.len()].copy_from_slice(&b);
    // Sign-extend 32-bit values.
    i64::from(i32::from_le_bytes([v[0], v[1], v[2], v[3]]))
}

/// 0x6091 / 0x6092 applied (Faulhaber file, 0x608F = 3000/1): feed 6000 per shaft turn with
/// gear 1/1 makes a position unit half a count. PP to 0x607A = 40000 units ends the truth at
/// 20000 counts, cruises at 0x6081 = 20000 units/s = 10000 counts/s (within 2 %), 0x6064
/// reads units, 0x6063 counts, 0x606C units/s; a gear 2/1 then makes the unit a count again.
#[test]
fn faulhaber_gear_and_feed_units_from_truth() {
    let (mut n, _) = vendor("faulhaber", 3);
    put_sub(&mut n, 0x6092, 1, 6000);
    put_sub(&mut n, 0x6092, 2, 1);
    put(&mut n, 0x6060, 1);
    put(&mut n, 0x6081, 20_000);
    put(&mut n, 0x6083, 30_000);
    put(&mut n, 0x6084, 30_000);
    put(&mut n, 0x6067, 20);
    enable(&mut n);
    put(&mut n, 0x607A, 40_000);
    put(&mut n, 0x6040, 0x1F);
    let mut truth = run(&mut n, 5);
    put(&mut n, 0x6040, 0x0F);
    let mut v_obj = 0;
    for _ in 0..80 {
        truth.extend(run(&mut n, 50));
        v_obj = v_obj.max(get_i64(&mut n, 0x606C));
    }
    let peak = truth.iter().map(|t| t.1).fold(0.0, f64::max);
    assert!((peak - 10_000.0).abs() <= 200.0, "cruise {peak} counts/s");
    assert!((v_obj - 20_000).abs() <= 400, "0x606C {v_obj} units/s");
    let end = truth.last().expect("ran").0;
    assert!((end - 20_000.0).abs() < 10.0, "truth {end} counts");
    assert!(
        (get_i64(&mut n, 0x6064) - 40_000).abs() <= 20,
        "0x6064 in units"
    );
    assert!(
        (get_i64(&mut n, 0x6063) - 20_000).abs() <= 10,
        "0x6063 in counts"
    );
    assert!(statusword(&mut n) & (1 << 10) != 0, "target reached");
    println!("units: cruise {peak:.1} counts/s of 10000, end {end:.2} counts of 20000");
    put_sub(&mut n, 0x6091, 1, 2);
    put_sub(&mut n, 0x6091, 2, 1);
    run(&mut n, 2);
    assert!(
        (get_i64(&mut n, 0x6064) - 20_000).abs() <= 10,
        "gear 2: unit = count"
    );
}
