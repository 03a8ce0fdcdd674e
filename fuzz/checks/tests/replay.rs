//! Replays every committed fuzz input on stable: the seed corpora (`fuzz/corpus/<target>/`)
//! and the minimised crash inputs (`fuzz/regressions/<target>/`), through the same checks
//! the fuzz targets run. A corpus is small by design (see docs/fuzzing.md).

use std::path::{Path, PathBuf};

use rig_rt::alloc_count::CountingAlloc;

// The targets assert "no allocation" on the RT-safe paths: count them here too.
#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz")
}

fn inputs(kind: &str, target: &str) -> Vec<PathBuf> {
    let dir = fuzz_dir().join(kind).join(target);
    let Ok(rd) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    v.sort();
    v
}

fn replay(kind: &str) -> usize {
    let mut n = 0;
    for t in rig_fuzz_checks::TARGETS {
        for p in inputs(kind, t) {
            let data = std::fs::read(&p).unwrap();
            let r = std::panic::catch_unwind(|| rig_fuzz_checks::run(t, &data));
            assert!(r.is_ok(), "{t}: {} fails", p.display());
            n += 1;
        }
    }
    n
}

#[test]
fn every_target_has_a_fuzz_target_and_a_seed_corpus() {
    for t in rig_fuzz_checks::TARGETS {
        let src = fuzz_dir().join("fuzz_targets").join(format!("{t}.rs"));
        assert!(src.is_file(), "{} missing", src.display());
        assert!(!inputs("corpus", t).is_empty(), "no seed corpus for {t}");
    }
}

#[test]
fn seed_corpora_replay() {
    let n = replay("corpus");
    assert!(n >= rig_fuzz_checks::TARGETS.len(), "{n} inputs");
}

#[test]
fn regression_inputs_replay() {
    // The committed findings (docs/fuzzing.md): a missing or emptied directory must fail,
    // not pass with nothing replayed. Raise these when a finding is added.
    for (target, least) in [("emulator", 1), ("master", 2)] {
        let n = inputs("regressions", target).len();
        assert!(
            n >= least,
            "{n} regression inputs for {target}, expected at least {least}"
        );
    }
    let n = replay("regressions");
    assert!(n >= 3, "{n} regression inputs replayed");
}

/// The checks do find something: a known-bad input for a checked invariant panics (a replay
/// that cannot fail proves nothing).
#[test]
fn checks_can_fail() {
    assert!(std::panic::catch_unwind(|| rig_fuzz_checks::run("nope", b"")).is_err());
    // The CiA 402 graph: SWITCH ON DISABLED never goes straight to OPERATION ENABLED.
    use rig_cia402::PowerState::*;
    assert!(!rig_fuzz_checks::emulator::legal(
        SwitchOnDisabled,
        OperationEnabled
    ));
    assert!(rig_fuzz_checks::emulator::legal(
        SwitchedOn,
        OperationEnabled
    ));
    assert!(rig_fuzz_checks::emulator::legal(
        OperationEnabled,
        SwitchOnDisabled
    ));
    // "Switch on + enable operation" chains 3+4 (the drive does, as CiA 402 says; the oracle
    // once refused it: docs/fuzzing.md, finding 5). One command, not two: never from
    // SWITCH ON DISABLED, never from FAULT.
    assert!(rig_fuzz_checks::emulator::legal(
        ReadyToSwitchOn,
        OperationEnabled
    ));
    assert!(!rig_fuzz_checks::emulator::legal(Fault, OperationEnabled));
}

/// The master bench reaches the run phase and commands torque (else the master target would
/// only ever test bring-up).
#[test]
fn the_master_bench_reaches_the_run_phase() {
    let (phase, torques) = rig_fuzz_checks::master::clean_run(300);
    assert_eq!(phase, target_rt::master::Phase::Run);
    assert!(torques > 100, "{torques} RPDOs with torque");
}

/// Regression of the master target's finding (docs/fuzzing.md, "Findings"): after a stop in
/// the run phase, the very next RPDO carries quick stop (0x0002), not the enable operation
/// computed before the stop.
#[test]
fn the_stop_controlword_goes_out_with_the_next_rpdo() {
    let cws = rig_fuzz_checks::master::controlwords_after_stop(300);
    assert_eq!(cws.first(), Some(&0x0002), "{cws:04X?}");
}

/// The same in the enable phase: a stop requested while a drive is being enabled never lets
/// it enter OPERATION ENABLED afterwards.
#[test]
fn a_stop_in_the_enable_phase_never_enables_a_drive() {
    let warm = rig_fuzz_checks::master::enable_after_stop_in_enable_phase(300);
    assert_eq!(warm, None, "a drive was enabled after the stop");
}

/// The emulator target starts each input from a copy of one warmed-up emulator: on every
/// emulator seed the copy sends the same frames and ends in the same state as a fresh one.
#[test]
fn the_emulator_snapshot_behaves_as_a_fresh_emulator() {
    let seeds = inputs("corpus", "emulator");
    assert!(!seeds.is_empty());
    for p in seeds {
        let data = std::fs::read(&p).unwrap();
        rig_fuzz_checks::emulator::snapshot_is_fresh(&data);
    }
}

/// The master target starts each input from a cached copy of the bench after its warm-up:
/// on every master seed and regression input, and with other warm-up lengths (the first
/// byte, so that copies are also taken from a shorter warm-up cached before), the copy puts
/// the same frames on the bus as a bench built and warmed up for that input.
#[test]
fn the_master_snapshot_behaves_as_a_fresh_bench() {
    let mut seeds = inputs("corpus", "master");
    seeds.extend(inputs("regressions", "master"));
    assert!(!seeds.is_empty());
    let mut compared = 0;
    for (i, p) in seeds.iter().enumerate() {
        let mut data = std::fs::read(p).unwrap();
        // Own warm-up first, then a longer one, then one between two cached ones.
        for warm in [None, Some(250u8), Some(40 + (i as u8 % 7) * 31)] {
            if let (Some(w), Some(first)) = (warm, data.first_mut()) {
                *first = w;
            }
            let copy = rig_fuzz_checks::master::frames_trace(&data, true);
            let fresh = rig_fuzz_checks::master::frames_trace(&data, false);
            assert_eq!(copy.is_some(), fresh.is_some());
            if let (Some(copy), Some(fresh)) = (copy, fresh) {
                assert!(!copy.is_empty(), "{}", p.display());
                assert!(
                    copy == fresh,
                    "{}: the snapshot's frames differ",
                    p.display()
                );
                compared += 1;
            }
        }
    }
    assert!(compared > 0);
}

/// The incremental dictionary check finds what the full one finds: a value written past its
/// limits after a first (clean) check fails the next check.
#[test]
fn the_incremental_od_check_sees_a_changed_entry() {
    use rig_canopen::od::Value;
    let mut od = rig_fuzz_checks::canopen::drive_od();
    let mut checker = rig_fuzz_checks::canopen::OdChecker::new();
    checker.check(&od);
    checker.check(&od);
    // A writable entry with an upper SDO limit; the application write skips the limits.
    let (index, sub, above) = od
        .entries()
        .filter(|e| e.access.writable())
        .find_map(|e| match e.high? {
            Value::U8(h) if h < u8::MAX => Some((e.index, e.sub, Value::U8(h + 1))),
            Value::U16(h) if h < u16::MAX => Some((e.index, e.sub, Value::U16(h + 1))),
            Value::U32(h) if h < u32::MAX => Some((e.index, e.sub, Value::U32(h + 1))),
            _ => None,
        })
        .expect("the drive has a limited entry");
    od.set_value(index, sub, above).unwrap();
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| checker.check(&od)));
    assert!(
        r.is_err(),
        "a value above the limit passed the incremental check"
    );
    // A PDO made valid with a mapping beyond 64 bits: the PDO part runs again.
    let mut od = rig_fuzz_checks::canopen::drive_od();
    let mut checker = rig_fuzz_checks::canopen::OdChecker::new();
    checker.check(&od);
    let cob = od.get_u32(0x1800, 1).unwrap();
    od.set_u32(0x1800, 1, cob | 0x8000_0000).unwrap();
    checker.check(&od);
    for sub in 1..=8u8 {
        let _ = od.set_u32(0x1A00, sub, 0x6041_0040);
    }
    let _ = od.set_u8(0x1A00, 0, 8);
    od.set_u32(0x1800, 1, cob & !0x8000_0000).unwrap();
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| checker.check(&od)));
    assert!(
        r.is_err(),
        "a bad valid mapping passed the incremental check"
    );
}
