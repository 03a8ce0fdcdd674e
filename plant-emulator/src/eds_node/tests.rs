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
