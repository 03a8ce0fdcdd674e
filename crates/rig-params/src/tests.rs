use super::*;
use serde_json::json;
use std::time::Duration;

const MODES: &[&str] = &["position", "velocity", "torque"];

static SCHEMA: &[ParamSpec] = &[
    ParamSpec {
        name: "kp",
        ty: ParamType::F64,
        unit: "A/rad",
        min: Some(0.0),
        max: Some(100.0),
        default: ParamValue::F64(2.5),
        description: "Position gain",
        writable_while_running: true,
    },
    ParamSpec {
        name: "lost_cycles_limit",
        ty: ParamType::I64,
        unit: "cycles",
        min: Some(1.0),
        max: Some(50.0),
        default: ParamValue::I64(3),
        description: "Consecutive lost cycles before the drives are disabled",
        writable_while_running: false,
    },
    ParamSpec {
        name: "feedforward",
        ty: ParamType::Bool,
        unit: "",
        min: None,
        max: None,
        default: ParamValue::Bool(true),
        description: "Use velocity feed-forward | pipe",
        writable_while_running: true,
    },
    ParamSpec {
        name: "mode",
        ty: ParamType::Enum(MODES),
        unit: "",
        min: None,
        max: None,
        default: ParamValue::Enum(std::borrow::Cow::Borrowed("position")),
        description: "Control mode",
        writable_while_running: false,
    },
];

/// The example process params struct.
#[derive(Debug, Clone, PartialEq)]
struct Demo {
    kp: f64,
    lost_cycles_limit: i64,
    feedforward: bool,
    mode: &'static str,
}

impl Default for Demo {
    fn default() -> Self {
        Demo {
            kp: 2.5,
            lost_cycles_limit: 3,
            feedforward: true,
            mode: "position",
        }
    }
}

impl ParamSet for Demo {
    fn schema() -> &'static [ParamSpec] {
        SCHEMA
    }
    fn get(&self, name: &str) -> Option<ParamValue> {
        Some(match name {
            "kp" => ParamValue::F64(self.kp),
            "lost_cycles_limit" => ParamValue::I64(self.lost_cycles_limit),
            "feedforward" => ParamValue::Bool(self.feedforward),
            "mode" => ParamValue::Enum(self.mode.into()),
            _ => return None,
        })
    }
    fn set(&mut self, name: &str, v: &ParamValue) -> Result<(), ParamError> {
        let bad = || ParamError::Rejected {
            name: name.to_owned(),
            reason: "wrong value variant".into(),
        };
        match name {
            "kp" => self.kp = v.as_f64().ok_or_else(bad)?,
            "lost_cycles_limit" => self.lost_cycles_limit = v.as_i64().ok_or_else(bad)?,
            "feedforward" => self.feedforward = v.as_bool().ok_or_else(bad)?,
            "mode" => {
                let s = v.as_enum().ok_or_else(bad)?;
                self.mode = MODES.iter().find(|m| **m == s).copied().ok_or_else(bad)?;
            }
            _ => {
                return Err(ParamError::UnknownName {
                    name: name.to_owned(),
                })
            }
        }
        Ok(())
    }
}

fn obj(v: serde_json::Value) -> serde_json::Map<String, serde_json::Value> {
    v.as_object().unwrap().clone()
}

#[test]
fn param_value_serde_is_plain_json() {
    assert_eq!(
        serde_json::to_value(ParamValue::F64(1.5)).unwrap(),
        json!(1.5)
    );
    assert_eq!(
        serde_json::to_value(ParamValue::I64(-3)).unwrap(),
        json!(-3)
    );
    assert_eq!(
        serde_json::to_value(ParamValue::Bool(true)).unwrap(),
        json!(true)
    );
    assert_eq!(
        serde_json::to_value(ParamValue::Enum("a".into())).unwrap(),
        json!("a")
    );
    let v: ParamValue = serde_json::from_str("7").unwrap();
    assert_eq!(v, ParamValue::I64(7));
    let v: ParamValue = serde_json::from_str("7.25").unwrap();
    assert_eq!(v, ParamValue::F64(7.25));
    let v: ParamValue = serde_json::from_str("false").unwrap();
    assert_eq!(v, ParamValue::Bool(false));
    let v: ParamValue = serde_json::from_str("\"torque\"").unwrap();
    assert_eq!(v, ParamValue::Enum("torque".into()));
    assert!(serde_json::from_str::<ParamValue>("null").is_err());
    assert!(serde_json::from_str::<ParamValue>("[1]").is_err());
}

#[test]
fn validate_checks_type_range_enum_and_finiteness() {
    let kp = &SCHEMA[0];
    assert_eq!(validate(kp, &json!(3)).unwrap(), ParamValue::F64(3.0));
    assert_eq!(validate(kp, &json!(100.0)).unwrap(), ParamValue::F64(100.0));
    assert!(matches!(
        validate(kp, &json!(100.5)),
        Err(ParamError::OutOfRange { .. })
    ));
    assert!(matches!(
        validate(kp, &json!(-0.1)),
        Err(ParamError::OutOfRange { .. })
    ));
    assert!(matches!(
        validate(kp, &json!("3")),
        Err(ParamError::WrongType { .. })
    ));
    let inf: serde_json::Value = serde_json::from_str("1e400").unwrap_or(json!(null));
    assert!(validate(kp, &inf).is_err());

    let lim = &SCHEMA[1];
    assert_eq!(validate(lim, &json!(5)).unwrap(), ParamValue::I64(5));
    assert!(matches!(
        validate(lim, &json!(5.0)),
        Err(ParamError::WrongType { .. })
    ));
    assert!(matches!(
        validate(lim, &json!(0)),
        Err(ParamError::OutOfRange { .. })
    ));

    let ff = &SCHEMA[2];
    assert_eq!(
        validate(ff, &json!(false)).unwrap(),
        ParamValue::Bool(false)
    );
    assert!(matches!(
        validate(ff, &json!(1)),
        Err(ParamError::WrongType { .. })
    ));

    let mode = &SCHEMA[3];
    assert_eq!(
        validate(mode, &json!("torque")).unwrap(),
        ParamValue::Enum("torque".into())
    );
    let e = validate(mode, &json!("speed")).unwrap_err();
    assert!(matches!(e, ParamError::NotInEnum { .. }));
    assert!(e.to_string().contains("speed"), "{e}");
}

#[test]
fn error_messages_say_what_was_wrong() {
    let e = validate(&SCHEMA[0], &json!(101)).unwrap_err();
    assert_eq!(
        e.to_string(),
        "parameter `kp` = 101 is out of range [0, 100]"
    );
    let e = validate(&SCHEMA[1], &json!("x")).unwrap_err();
    assert_eq!(
        e.to_string(),
        "parameter `lost_cycles_limit` expects an integer (i64), got string \"x\""
    );
}

#[test]
fn batch_applies_all_or_nothing_and_reports_every_error() {
    let cur = Demo::default();
    let next = apply_batch(&cur, &obj(json!({"kp": 7.0, "mode": "torque"})), false).unwrap();
    assert_eq!(next.kp, 7.0);
    assert_eq!(next.mode, "torque");
    assert_eq!(changed_names(&cur, &next), vec!["kp", "mode"]);

    let err = apply_batch(
        &cur,
        &obj(json!({"kp": 7.0, "nope": 1, "lost_cycles_limit": 99, "feedforward": "yes"})),
        false,
    )
    .unwrap_err();
    let kinds: Vec<_> = err.errors.iter().map(|e| (e.name(), e.kind())).collect();
    assert_eq!(kinds.len(), 3, "{err}");
    assert!(kinds.contains(&("nope", "unknown_name")));
    assert!(kinds.contains(&("lost_cycles_limit", "out_of_range")));
    assert!(kinds.contains(&("feedforward", "wrong_type")));
    assert!(!err.only_read_only());
    assert_eq!(cur, Demo::default());
}

#[test]
fn batch_refuses_read_only_while_running_but_accepts_unchanged_value() {
    let cur = Demo::default();
    let err =
        apply_batch(&cur, &obj(json!({"kp": 1.0, "lost_cycles_limit": 9})), true).unwrap_err();
    assert_eq!(err.errors.len(), 1);
    assert!(err.only_read_only());
    assert!(err
        .to_string()
        .contains("read-only while the cycle is running"));
    // Same value as now: accepted even while running.
    let next = apply_batch(&cur, &obj(json!({"kp": 1.0, "lost_cycles_limit": 3})), true).unwrap();
    assert_eq!(next.kp, 1.0);
    // Stopped: allowed.
    let next = apply_batch(&cur, &obj(json!({"lost_cycles_limit": 9})), false).unwrap();
    assert_eq!(next.lost_cycles_limit, 9);
}

#[test]
fn markdown_and_openapi_describe_every_param() {
    let md = markdown_table::<Demo>();
    let lines: Vec<_> = md.lines().collect();
    assert_eq!(lines.len(), 2 + SCHEMA.len());
    assert!(lines[0].starts_with("| name | type | unit | range | default | writable |"));
    assert!(md.contains("| `kp` | f64 | A/rad | [0, 100] | 2.5 | always | Position gain |"));
    assert!(md.contains("| `lost_cycles_limit` | i64 | cycles | [1, 50] | 3 | stopped only |"));
    assert!(md.contains("position, velocity, torque"));
    assert!(md.contains("feed-forward \\| pipe"), "pipes escaped");

    let s = openapi_schema::<Demo>();
    assert_eq!(s["type"], "object");
    assert_eq!(s["additionalProperties"], false);
    assert_eq!(s["properties"]["kp"]["type"], "number");
    assert_eq!(s["properties"]["kp"]["maximum"], 100.0);
    assert_eq!(s["properties"]["lost_cycles_limit"]["type"], "integer");
    assert_eq!(s["properties"]["mode"]["enum"], json!(MODES));
    assert_eq!(s["properties"]["feedforward"]["type"], "boolean");
    assert_eq!(s["properties"].as_object().unwrap().len(), SCHEMA.len());
}

#[test]
fn defaults_validate_and_match_the_struct_default() {
    let base = Demo {
        kp: 0.0,
        lost_cycles_limit: 50,
        feedforward: false,
        mode: "torque",
    };
    assert_eq!(with_defaults(base).unwrap(), Demo::default());
    for spec in SCHEMA {
        assert_eq!(Demo::default().get(spec.name).as_ref(), Some(&spec.default));
    }
}

fn fast() -> ChannelConfig {
    ChannelConfig {
        ring_capacity: 2,
        poll_interval: Duration::from_millis(1),
        ack_timeout: Duration::from_millis(300),
    }
}

#[tokio::test]
async fn patch_applies_immediately_when_not_running() {
    let ch = ParamChannel::with_config(Demo::default(), fast());
    let out = ch
        .handle
        .patch(&obj(json!({"kp": 4.0})), None)
        .await
        .unwrap();
    assert_eq!(out.version, 1);
    assert_eq!(out.applied, AppliedAt::NotRunning);
    assert_eq!(out.changed, vec!["kp"]);
    assert_eq!(ch.handle.get().0.kp, 4.0);
    // Stale If-Match: conflict and nothing changed.
    let e = ch
        .handle
        .patch(&obj(json!({"kp": 5.0})), Some(0))
        .await
        .unwrap_err();
    assert_eq!(
        e,
        PatchError::Conflict {
            expected: 0,
            current: 1
        }
    );
    assert_eq!(
        ch.handle.get(),
        (
            Demo {
                kp: 4.0,
                ..Demo::default()
            },
            1
        )
    );
    // Matching If-Match passes.
    ch.handle
        .patch(&obj(json!({"kp": 5.0})), Some(1))
        .await
        .unwrap();
    // Invalid batch: nothing changed, version kept.
    let e = ch
        .handle
        .patch(&obj(json!({"kp": 5000.0})), None)
        .await
        .unwrap_err();
    assert!(matches!(e, PatchError::Invalid(_)));
    assert_eq!(ch.handle.version(), 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn running_cycle_applies_snapshot_at_a_boundary_and_acks() {
    let ParamChannel {
        handle,
        mut cycle_end,
        initial,
    } = ParamChannel::with_config(Demo::default(), fast());
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stop2 = stop.clone();
    // Simulated cycle thread: 1 cycle per 200 us, records the kp in force at each cycle.
    let cycle = std::thread::spawn(move || {
        let mut current = initial;
        cycle_end.start(&mut current);
        let mut seen = Vec::new();
        let mut applied = Vec::new();
        let mut n = 0u64;
        while !stop2.load(std::sync::atomic::Ordering::Relaxed) {
            if let Some(a) = cycle_end.apply_pending(&mut current, n, n as f64 * 1e-3) {
                applied.push(a);
            }
            seen.push((n, current.kp));
            n += 1;
            std::thread::sleep(Duration::from_micros(200));
        }
        cycle_end.stop();
        (seen, applied)
    });
    while !handle.is_running() {
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    let out = handle.patch(&obj(json!({"kp": 9.0})), None).await.unwrap();
    let AppliedAt::Cycle { cycle: at, time_s } = out.applied else {
        panic!("expected a cycle, got {:?}", out.applied)
    };
    assert_eq!(time_s, at as f64 * 1e-3);
    // Read-only while running is refused.
    let e = handle
        .patch(&obj(json!({"lost_cycles_limit": 10})), None)
        .await
        .unwrap_err();
    assert!(matches!(e, PatchError::Invalid(ref b) if b.only_read_only()));
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let (seen, applied) = cycle.join().unwrap();
    assert_eq!(applied.len(), 1);
    assert_eq!(applied[0].cycle, at);
    assert_eq!(applied[0].version, 1);
    // The new value is in force exactly from cycle `at` on, never before.
    for (n, kp) in seen {
        assert_eq!(kp, if n < at { 2.5 } else { 9.0 }, "cycle {n}");
    }
    assert!(!handle.is_running());
    // Stopped now: a read-only change applies at once.
    let out = handle
        .patch(&obj(json!({"lost_cycles_limit": 10})), None)
        .await
        .unwrap();
    assert_eq!(out.applied, AppliedAt::NotRunning);
}

#[tokio::test]
async fn stopped_cycle_picks_up_changes_on_start_and_skips_stale_snapshots() {
    let ParamChannel {
        handle,
        mut cycle_end,
        initial,
    } = ParamChannel::with_config(Demo::default(), fast());
    let mut current = initial;
    cycle_end.start(&mut current);
    // The cycle never calls apply_pending, then stops while the patch waits.
    let h2 = handle.clone();
    let waiter = tokio::spawn(async move { h2.patch(&obj(json!({"kp": 1.0})), None).await });
    tokio::time::sleep(Duration::from_millis(20)).await;
    cycle_end.stop();
    let out = waiter.await.unwrap().unwrap();
    assert_eq!(out.applied, AppliedAt::NotRunning);
    // While stopped, another change.
    handle.patch(&obj(json!({"kp": 2.0})), None).await.unwrap();
    cycle_end.start(&mut current);
    assert_eq!(current.kp, 2.0);
    assert_eq!(cycle_end.applied_version(), 2);
    // The queued v1 snapshot is stale and must not roll kp back.
    assert_eq!(cycle_end.apply_pending(&mut current, 0, 0.0), None);
    assert_eq!(current.kp, 2.0);
}

#[tokio::test]
async fn stalled_cycle_reports_pending_then_applies_later() {
    let ParamChannel {
        handle,
        mut cycle_end,
        initial,
    } = ParamChannel::with_config(Demo::default(), fast());
    let mut current = initial;
    cycle_end.start(&mut current);
    let out = handle.patch(&obj(json!({"kp": 3.0})), None).await.unwrap();
    assert_eq!(out.applied, AppliedAt::Pending);
    assert_eq!(handle.version(), 1);
    let a = cycle_end.apply_pending(&mut current, 42, 0.042).unwrap();
    assert_eq!((a.version, a.cycle), (1, 42));
    assert_eq!(current.kp, 3.0);
    // The late ack is discarded; the next patch works normally.
    let h2 = handle.clone();
    let waiter = tokio::spawn(async move { h2.patch(&obj(json!({"kp": 4.0})), None).await });
    let mut got = None;
    for n in 43..1000 {
        tokio::time::sleep(Duration::from_millis(1)).await;
        if let Some(a) = cycle_end.apply_pending(&mut current, n, 0.0) {
            got = Some(a);
            break;
        }
    }
    let a = got.unwrap();
    let out = waiter.await.unwrap().unwrap();
    assert_eq!(
        out.applied,
        AppliedAt::Cycle {
            cycle: a.cycle,
            time_s: 0.0
        }
    );
    assert_eq!(out.version, 2);
}

mod declared {
    //! A params struct declared with `param_set!` / `param_enum!`.
    use super::obj;
    use crate::{ParamEnum, ParamError, ParamSet, ParamSpec, ParamType, ParamValue};
    use serde_json::json;

    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Mode {
        Position,
        Torque,
    }

    crate::param_enum! {
        /// Names of [`Mode`].
        ModeNames: Mode { Position => "position", Torque => "torque" }
    }

    #[derive(Debug, Clone, PartialEq)]
    struct Declared {
        kp: f64,
        limits: [i64; 2],
        feedforward: bool,
        mode: Mode,
        internal: u8,
    }

    impl Default for Declared {
        fn default() -> Self {
            Declared {
                kp: 2.5,
                limits: [3, 3],
                feedforward: true,
                mode: Mode::Position,
                internal: 7,
            }
        }
    }

    crate::param_set! {
        impl ParamSet for Declared {
            kp: f64 [0.0, 100.0] "A/rad" = 2.5, always, "Position gain";
            limits[0] as "limit_x": i64 [1.0, 50.0] "cycles" = 3, stopped, "Limit of X";
            limits[1] as "limit_y": i64 [1.0, 50.0] "cycles" = 3, stopped, "Limit of Y";
            feedforward: bool = true, always, "Use velocity feed-forward";
            mode: enum(ModeNames) = "position", stopped, "Control mode";
        }
    }

    #[test]
    fn the_declaration_gives_schema_get_and_set() {
        let s = Declared::schema();
        let names: Vec<_> = s.iter().map(|s| s.name).collect();
        assert_eq!(names, ["kp", "limit_x", "limit_y", "feedforward", "mode"]);
        assert_eq!(s[0].unit, "A/rad");
        assert_eq!((s[0].min, s[0].max), (Some(0.0), Some(100.0)));
        assert!(s[0].writable_while_running);
        assert_eq!(s[1].ty, ParamType::I64);
        assert!(!s[1].writable_while_running);
        assert_eq!((s[3].unit, s[3].min, s[3].max), ("", None, None));
        assert_eq!(s[4].ty, ParamType::Enum(&["position", "torque"]));
        assert_eq!(ModeNames::NAMES, ["position", "torque"]);
        assert_eq!(s[4].default, ParamValue::Enum("position".into()));
        crate::check_schema_consistency(Declared::default()).unwrap();

        let mut d = Declared::default();
        d.set("limit_y", &ParamValue::I64(9)).unwrap();
        d.set("mode", &ParamValue::Enum("torque".into())).unwrap();
        d.set("kp", &ParamValue::I64(4)).unwrap(); // widened, as validate() does
        assert_eq!((d.limits, d.mode, d.kp), ([3, 9], Mode::Torque, 4.0));
        assert_eq!(d.get("limit_y"), Some(ParamValue::I64(9)));
        assert_eq!(d.get("mode"), Some(ParamValue::Enum("torque".into())));
        assert_eq!(d.get("internal"), None);
        assert_eq!(d.internal, 7);
    }

    /// Counts the allocations of the current thread (the test binary's allocator).
    struct Counting;

    thread_local! {
        static ALLOCATIONS: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
    }

    // SAFETY: forwards to the system allocator; the counter is a const-initialized
    // thread-local without destructor, so touching it cannot allocate or recurse.
    unsafe impl std::alloc::GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
            ALLOCATIONS.with(|n| n.set(n.get() + 1));
            // SAFETY: the caller's contract is passed on unchanged.
            unsafe { std::alloc::System.alloc(layout) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
            // SAFETY: as above.
            unsafe { std::alloc::System.dealloc(ptr, layout) }
        }
    }

    #[global_allocator]
    static COUNTING: Counting = Counting;

    #[test]
    fn generated_get_and_set_do_not_allocate() {
        let mut d = Declared::default();
        let values = [
            ("kp", ParamValue::F64(3.0)),
            ("limit_y", ParamValue::I64(5)),
            ("feedforward", ParamValue::Bool(false)),
            (
                "mode",
                ParamValue::Enum(std::borrow::Cow::Borrowed("torque")),
            ),
        ];
        let before = ALLOCATIONS.with(|n| n.get());
        for (name, v) in &values {
            d.set(name, v).unwrap();
            assert_eq!(d.get(name).as_ref(), Some(v));
        }
        assert_eq!(ALLOCATIONS.with(|n| n.get()), before);
    }

    #[test]
    fn the_declaration_refuses_wrong_variants_and_unknown_names() {
        let mut d = Declared::default();
        let kinds = [
            d.set("kp", &ParamValue::Bool(true)),
            d.set("limit_x", &ParamValue::F64(1.5)),
            d.set("mode", &ParamValue::Enum("velocity".into())),
            d.set("feedforward", &ParamValue::I64(1)),
            d.set("internal", &ParamValue::I64(1)),
        ]
        .map(|r| r.unwrap_err().kind());
        assert_eq!(
            kinds,
            [
                "rejected",
                "rejected",
                "rejected",
                "rejected",
                "unknown_name"
            ]
        );
        assert_eq!(d, Declared::default());
    }

    #[derive(Debug, Clone, PartialEq, Default)]
    struct Twice {
        a: f64,
        b: f64,
    }

    crate::param_set! {
        impl ParamSet for Twice {
            a: f64 [0.0, 1.0] "" = 0.0, always, "A";
            b as "a": f64 [0.0, 1.0] "" = 0.0, always, "A again";
        }
    }

    #[test]
    fn a_name_declared_twice_is_found() {
        let e = crate::check_schema_consistency(Twice::default()).unwrap_err();
        assert_eq!(e, crate::SchemaError::DuplicateName { name: "a" });
    }

    /// Nested structs (the shape a cycle reads), integer fields of their own width, a value
    /// kept in another unit (`via`), and defaults read from `Default`.
    #[derive(Debug, Clone, Copy, PartialEq)]
    struct Limits {
        max_permille: u16,
        counts: f64,
    }

    #[derive(Debug, Clone, Copy, PartialEq)]
    struct Inner {
        gain: f64,
        limits: Limits,
        mode: Mode,
    }

    #[derive(Debug, Clone, PartialEq)]
    struct Nested {
        period_s: f64,
        inner: Inner,
        flags: [bool; 2],
        not_a_parameter: u8,
    }

    impl Default for Nested {
        fn default() -> Self {
            Nested {
                period_s: 1e-3,
                inner: Inner {
                    gain: 0.75,
                    limits: Limits {
                        max_permille: 1_200,
                        counts: 4096.0,
                    },
                    mode: Mode::Torque,
                },
                flags: [true, false],
                not_a_parameter: 9,
            }
        }
    }

    /// The period in us, kept in seconds; only whole microseconds are representable.
    struct PeriodUs;

    impl crate::ParamAccess for PeriodUs {
        type Field = f64;
        type Value = i64;
        fn read(s: &f64) -> i64 {
            (s * 1e6).round() as i64
        }
        fn write(s: &mut f64, us: i64) -> Result<(), &'static str> {
            if us % 10 != 0 {
                return Err("not a multiple of 10 us");
            }
            *s = us as f64 / 1e6;
            Ok(())
        }
    }

    crate::param_set! {
        impl ParamSet for Nested {
            period_s as "period_us": i64 via PeriodUs [100.0, 1e5] "us", stopped, "Period";
            inner.gain: f64 [0.0, 1.0] "1", always, "Gain";
            inner.limits.max_permille: i64 [0.0, 65_535.0] "‰", stopped, "Limit";
            inner.limits.counts as "counts": i64 [1.0, 1e9] "counts/rev", always, "Counts";
            inner.mode as "inner_mode": enum(ModeNames), always, "Mode";
            flags[1] as "second_flag": bool, always, "Second flag";
            inner.gain as "gain_with_default": f64 = 0.75, always, "Gain again, default given";
        }
    }

    #[test]
    fn nested_paths_int_fields_access_and_code_defaults() {
        let s = Nested::schema();
        let names: Vec<_> = s.iter().map(|s| s.name).collect();
        assert_eq!(
            names,
            [
                "period_us",
                "gain",
                "max_permille",
                "counts",
                "inner_mode",
                "second_flag",
                "gain_with_default"
            ]
        );
        let defaults: Vec<_> = s.iter().map(|s| s.default.clone()).collect();
        assert_eq!(
            defaults,
            [
                ParamValue::I64(1000),
                ParamValue::F64(0.75),
                ParamValue::I64(1_200),
                ParamValue::I64(4096),
                ParamValue::Enum("torque".into()),
                ParamValue::Bool(false),
                ParamValue::F64(0.75),
            ]
        );
        assert_eq!(s[0].ty, ParamType::I64);
        assert_eq!(s[4].ty, ParamType::Enum(&["position", "torque"]));
        assert!(std::ptr::eq(Nested::schema(), s));
        crate::check_schema_consistency(Nested::default()).unwrap();

        let mut n = Nested::default();
        n.set("period_us", &ParamValue::I64(250)).unwrap();
        n.set("gain", &ParamValue::F64(0.5)).unwrap();
        n.set("max_permille", &ParamValue::I64(65_535)).unwrap();
        n.set("counts", &ParamValue::I64(131_072)).unwrap();
        n.set("inner_mode", &ParamValue::Enum("position".into()))
            .unwrap();
        n.set("second_flag", &ParamValue::Bool(true)).unwrap();
        assert_eq!(n.period_s, 250e-6);
        assert_eq!(n.inner.gain, 0.5);
        assert_eq!(n.inner.limits.max_permille, u16::MAX);
        assert_eq!(n.inner.limits.counts, 131_072.0);
        assert_eq!(n.inner.mode, Mode::Position);
        assert_eq!(n.flags, [true, true]);
        assert_eq!(n.not_a_parameter, 9);
        assert_eq!(n.get("period_us"), Some(ParamValue::I64(250)));
        assert_eq!(n.get("counts"), Some(ParamValue::I64(131_072)));
        assert_eq!(n.get("not_a_parameter"), None);

        // A value the field cannot hold, or its access refuses, changes nothing.
        let before = n.clone();
        let e = n.set("max_permille", &ParamValue::I64(65_536)).unwrap_err();
        assert_eq!(e.kind(), "rejected");
        assert!(e.to_string().contains("max_permille"), "{e}");
        let e = n.set("period_us", &ParamValue::I64(255)).unwrap_err();
        assert!(e.to_string().contains("multiple of 10"), "{e}");
        assert!(n.set("gain", &ParamValue::Bool(true)).is_err());
        assert_eq!(n, before);
        // Validation keeps the schema's ranges (the field width is only the last guard).
        let out = crate::apply_batch(&n, &obj(json!({"max_permille": 70_000})), false);
        assert_eq!(out.unwrap_err().errors[0].kind(), "out_of_range");
    }

    #[test]
    fn nested_get_and_set_do_not_allocate() {
        let mut n = Nested::default();
        let _ = Nested::schema(); // built once, off the measured section
        let values = [
            ("period_us", ParamValue::I64(500)),
            ("max_permille", ParamValue::I64(10)),
            ("counts", ParamValue::I64(10)),
            (
                "inner_mode",
                ParamValue::Enum(std::borrow::Cow::Borrowed("position")),
            ),
        ];
        let before = ALLOCATIONS.with(|n| n.get());
        for (name, v) in &values {
            n.set(name, v).unwrap();
            assert_eq!(n.get(name).as_ref(), Some(v));
        }
        assert_eq!(ALLOCATIONS.with(|n| n.get()), before);
    }

    /// Extension parameters: a second table appended at the first `schema()`, `get`/`set`
    /// of its names through the extension field.
    #[derive(Debug, Clone, PartialEq, Default)]
    struct Extra {
        gain: f64,
    }

    impl crate::ParamExtension for Extra {
        fn get_ext(&self, name: &str) -> Option<ParamValue> {
            (name == "extra_gain").then_some(ParamValue::F64(self.gain))
        }
        fn set_ext(&mut self, name: &str, v: &ParamValue) -> Result<(), ParamError> {
            match (name, v.as_f64()) {
                ("extra_gain", Some(x)) => {
                    self.gain = x;
                    Ok(())
                }
                _ => Err(ParamError::UnknownName { name: name.into() }),
            }
        }
    }

    #[derive(Debug, Clone, PartialEq, Default)]
    struct Extended {
        a: f64,
        ext: Extra,
    }

    fn add_extra(base: &'static [ParamSpec]) -> &'static [ParamSpec] {
        let mut v = base.to_vec();
        v.push(ParamSpec {
            name: "extra_gain",
            ty: ParamType::F64,
            unit: "1",
            min: Some(0.0),
            max: Some(10.0),
            default: ParamValue::F64(0.0),
            description: "Extension",
            writable_while_running: true,
        });
        Vec::leak(v)
    }

    crate::param_set! {
        impl ParamSet for Extended {
            a: f64 [0.0, 1.0] "" = 0.0, always, "A";
        }
        extend ext with add_extra;
    }

    #[test]
    fn an_extension_adds_parameters_to_the_schema_get_and_set() {
        let names: Vec<_> = Extended::schema().iter().map(|s| s.name).collect();
        assert_eq!(names, ["a", "extra_gain"]);
        assert!(std::ptr::eq(Extended::schema(), Extended::schema()));
        let mut e = Extended::default();
        e.set("extra_gain", &ParamValue::F64(2.0)).unwrap();
        assert_eq!(e.ext.gain, 2.0);
        assert_eq!(e.get("extra_gain"), Some(ParamValue::F64(2.0)));
        assert_eq!(e.get("a"), Some(ParamValue::F64(0.0)));
        assert!(e.set("nope", &ParamValue::F64(1.0)).is_err());
        let batch = json!({"extra_gain": 11.0});
        let out = crate::apply_batch(&e, batch.as_object().unwrap(), false);
        assert!(out.is_err(), "the range of the extension's spec holds");
        crate::check_schema_consistency(Extended::default()).unwrap();
    }
}
