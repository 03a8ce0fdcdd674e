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
