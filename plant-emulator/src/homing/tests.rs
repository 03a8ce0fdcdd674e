use super::*;

fn sw() -> Switches {
    Switches::for_counts_per_rev(1000.0)
}

fn params(method: i8) -> HomingParams {
    HomingParams {
        method,
        fast: 2000.0,
        slow: 500.0,
        acceleration: 20_000.0,
    }
}

/// Runs the generator with an ideal follower (actual = reference) from `start`: returns the
/// bits of the last tick, the home found and the positions visited.
fn home(method: i8, start: f64, ticks: usize) -> (u16, Option<f64>, Vec<f64>) {
    home_with(method, start, ticks, &sw())
}

fn home_with(method: i8, start: f64, ticks: usize, s: &Switches) -> (u16, Option<f64>, Vec<f64>) {
    let p = params(method);
    let mut h = Homing::at(start);
    let mut found = None;
    let mut bits = 0;
    let mut path = Vec::new();
    for k in 0..ticks {
        let cw = if k == 0 { 0x0F } else { 0x1F };
        let actual = h.reference.pos;
        let (b, f) = h.tick(cw, &p, s, actual, 0.001);
        bits = b;
        found = found.or(f);
        path.push(h.reference.pos);
    }
    (bits, found, path)
}

#[test]
fn index_pulses_are_found_in_the_direction_of_motion_only() {
    let s = sw();
    assert_eq!(s.index_between(200.0, 300.0, 1.0), Some(250.0));
    assert_eq!(s.index_between(300.0, 200.0, -1.0), Some(250.0));
    assert_eq!(s.index_between(300.0, 200.0, 1.0), None);
    assert_eq!(s.index_between(260.0, 1300.0, 1.0), Some(1250.0));
    assert_eq!(s.index_between(-800.0, -700.0, 1.0), Some(-750.0));
    assert_eq!(s.index_between(0.0, 100.0, 1.0), None);
}

#[test]
fn each_method_homes_on_its_switch_or_index() {
    // (method, start, expected home): limits at ±2000, index at 250 + k·1000.
    let cases = [
        (1, 0.0, -1750.0),
        (2, 0.0, 1250.0),
        (17, 0.0, -2000.0),
        (18, 0.0, 2000.0),
        (33, 0.0, -750.0),
        (34, 0.0, 250.0),
        (35, 123.0, 123.0),
        (37, -55.0, -55.0),
        // Starting on the switch: straight to leaving it.
        (1, -2100.0, -1750.0),
        (18, 2100.0, 2000.0),
    ];
    for (method, start, want) in cases {
        let (bits, found, path) = home(method, start, 20_000);
        assert_eq!(found, Some(want), "method {method} from {start}");
        assert_eq!(
            bits,
            SW_HOMING_ATTAINED | SW_TARGET_REACHED,
            "method {method}: {bits:04X}"
        );
        assert_eq!(*path.last().expect("ran"), want, "ends at home");
        let (lo, hi) = path
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), p| (l.min(*p), h.max(*p)));
        match method {
            1 | 17 => assert!(lo <= -2000.0, "reached the negative switch: {lo}"),
            2 | 18 => assert!(hi >= 2000.0, "reached the positive switch: {hi}"),
            _ => {}
        }
    }
}

#[test]
fn an_unknown_method_is_a_homing_error_and_halt_interrupts() {
    let (bits, found, _) = home(15, 0.0, 100);
    assert_eq!(found, None);
    assert_eq!(bits, SW_HOMING_ERROR | SW_TARGET_REACHED);
    // Not started: "interrupted or not started" (bit 10 only).
    let p = params(1);
    let mut h = Homing::at(0.0);
    assert_eq!(h.tick(0x0F, &p, &sw(), 0.0, 0.001).0, SW_TARGET_REACHED);
    for _ in 0..200 {
        let a = h.reference.pos;
        assert_eq!(h.tick(0x1F, &p, &sw(), a, 0.001).0, 0, "in progress");
    }
    assert!(h.reference.vel < 0.0, "searching the negative switch");
    let mut bits = 0;
    for _ in 0..1000 {
        let a = h.reference.pos;
        bits = h.tick(0x11F, &p, &sw(), a, 0.001).0;
    }
    assert_eq!(h.reference.vel, 0.0, "halted at rest");
    assert_eq!(bits, SW_TARGET_REACHED, "interrupted");
    assert!(!h.attained());
}

/// Home-switch methods with an ideal follower: a positive home switch (active at and above
/// 1100) for 3, 4, 19, 20; a negative one (active at and below -1100) for 5, 6, 21, 22; index
/// pulses at 250 + k·1000. From either side of the edge; the final approach runs at the
/// slow speed in the method's direction; a method whose polarity does not match the switch
/// runs into a limit switch and ends in a homing error.
#[test]
fn home_switch_methods_home_on_the_edge_or_the_index_beside_it() {
    let positive = Switches {
        home_low: 1100.0,
        home_high: f64::INFINITY,
        ..sw()
    };
    let negative = Switches {
        home_low: f64::NEG_INFINITY,
        home_high: -1100.0,
        ..sw()
    };
    // (method, switch, start, home, direction of the final approach)
    let cases = [
        (3, &positive, 0.0, 250.0, -1.0),
        (3, &positive, 1500.0, 250.0, -1.0),
        (4, &positive, 0.0, 1250.0, 1.0),
        (4, &positive, 1500.0, 1250.0, 1.0),
        (19, &positive, 0.0, 1100.0, -1.0),
        (19, &positive, 1500.0, 1100.0, -1.0),
        (20, &positive, 0.0, 1100.0, 1.0),
        (20, &positive, 1500.0, 1100.0, 1.0),
        (5, &negative, 0.0, -750.0, 1.0),
        (5, &negative, -1500.0, -750.0, 1.0),
        (6, &negative, 0.0, -1750.0, -1.0),
        (6, &negative, -1500.0, -1750.0, -1.0),
        (21, &negative, 0.0, -1100.0, 1.0),
        (22, &negative, 0.0, -1100.0, -1.0),
        (22, &negative, -1500.0, -1100.0, -1.0),
    ];
    for (method, s, start, want, dir) in cases {
        let (bits, found, path) = home_with(method, start, 20_000, s);
        assert_eq!(found, Some(want), "method {method} from {start}");
        assert_eq!(
            bits,
            SW_HOMING_ATTAINED | SW_TARGET_REACHED,
            "method {method}: {bits:04X}"
        );
        assert_eq!(*path.last().expect("ran"), want, "ends at home");
        // The edge is crossed in the method's direction at the slow speed (500/ms = 0.5 per
        // tick): the step at the crossing.
        let cross = path
            .windows(2)
            .filter(|w| s.home(w[0]) != s.home(w[1]))
            .map(|w| w[1] - w[0])
            .find(|d| d * dir > 0.0)
            .unwrap_or_else(|| panic!("method {method}: edge crossed in {dir}"));
        assert!(
            (cross.abs() - 0.5).abs() < 1e-6,
            "method {method}: slow approach {cross}"
        );
    }
    for (method, s) in [
        (5, &positive),
        (6, &positive),
        (3, &negative),
        (20, &negative),
    ] {
        let (bits, found, _) = home_with(method, 0.0, 20_000, s);
        assert_eq!(found, None, "method {method}");
        assert_eq!(bits, SW_HOMING_ERROR | SW_TARGET_REACHED, "method {method}");
    }
}

/// Methods 7..14 and 23..30 (CiA 402-2's figures) on a cam active from 200 to 1200, index
/// pulses at 250 + k·1000, limit switches at ±2000, with an ideal follower, from below the
/// cam, on it and above it: each homes on the edge or index the method names (exact counts),
/// crosses that edge last in the method's direction at the slow speed, and reverses at the
/// limit switch of its initial direction exactly when it starts on the side away from the
/// cam (the turning point within the braking distance past the switch).
#[test]
fn cam_methods_reverse_at_the_limit_and_home_on_their_edge_or_index() {
    let s = Switches {
        home_low: 200.0,
        home_high: 1200.0,
        ..sw()
    };
    // (method, the edge, home, direction of the last crossing, initial direction)
    let cases: [(i8, f64, f64, f64, f64); 16] = [
        (7, 200.0, -750.0, -1.0, 1.0),
        (8, 200.0, 250.0, 1.0, 1.0),
        (9, 1200.0, 250.0, -1.0, 1.0),
        (10, 1200.0, 1250.0, 1.0, 1.0),
        (11, 1200.0, 1250.0, 1.0, -1.0),
        (12, 1200.0, 250.0, -1.0, -1.0),
        (13, 200.0, 250.0, 1.0, -1.0),
        (14, 200.0, -750.0, -1.0, -1.0),
        (23, 200.0, 200.0, -1.0, 1.0),
        (24, 200.0, 200.0, 1.0, 1.0),
        (25, 1200.0, 1200.0, -1.0, 1.0),
        (26, 1200.0, 1200.0, 1.0, 1.0),
        (27, 1200.0, 1200.0, 1.0, -1.0),
        (28, 1200.0, 1200.0, -1.0, -1.0),
        (29, 200.0, 200.0, 1.0, -1.0),
        (30, 200.0, 200.0, -1.0, -1.0),
    ];
    // v² / 2a past the switch at the fast speed, plus a tick's travel.
    let braking = 2000.0f64.powi(2) / (2.0 * 20_000.0) + 2.0;
    for (method, edge, want, last, initial) in cases {
        for start in [-1000.0, 700.0, 1600.0] {
            let (bits, found, path) = home_with(method, start, 40_000, &s);
            let at = format!("method {method} from {start}");
            assert_eq!(found, Some(want), "{at}");
            assert_eq!(
                bits,
                SW_HOMING_ATTAINED | SW_TARGET_REACHED,
                "{at}: {bits:04X}"
            );
            assert_eq!(*path.last().expect("ran"), want, "{at}: ends at home");
            // The last crossing of the method's edge (the return to an edge home ends on it):
            // its direction and the slow speed.
            let cross = path
                .windows(2)
                .filter(|w| (w[0] < edge) != (w[1] < edge) && w[1] != edge)
                .map(|w| w[1] - w[0])
                .next_back()
                .unwrap_or_else(|| panic!("{at}: edge never crossed"));
            assert!(cross * last > 0.0, "{at}: last crossing {cross}");
            assert!(
                (cross.abs() - 0.5).abs() < 1e-6,
                "{at}: slow crossing {cross}"
            );
            // Away from the cam: below it for 11..14 / 27..30, above it for 7..10 / 23..26.
            let away = if initial > 0.0 {
                start > 1200.0
            } else {
                start < 200.0
            };
            let (lo, hi) = path
                .iter()
                .fold((f64::MAX, f64::MIN), |(l, h), p| (l.min(*p), h.max(*p)));
            let (turn, limit, other) = if initial > 0.0 {
                (hi, 2000.0, lo > -2000.0)
            } else {
                (-lo, 2000.0, hi < 2000.0)
            };
            assert!(other, "{at}: never at the other limit ({lo}, {hi})");
            if away {
                assert!(
                    turn >= limit && turn <= limit + braking,
                    "{at}: reversed at {turn} (limit {limit})"
                );
            } else {
                assert!(turn < limit, "{at}: no limit needed, reached {turn}");
            }
        }
    }
}

/// A cam method whose switch is not between the limits reverses once and then ends at the
/// other limit switch with a homing error; so does an index search that reaches a limit.
#[test]
fn cam_methods_without_a_switch_end_in_a_homing_error() {
    let none = Switches {
        home_low: 5000.0,
        home_high: 6000.0,
        ..sw()
    };
    for method in [7i8, 10, 11, 14, 23, 30] {
        let (bits, found, path) = home_with(method, 0.0, 40_000, &none);
        assert_eq!(found, None, "method {method}");
        assert_eq!(bits, SW_HOMING_ERROR | SW_TARGET_REACHED, "method {method}");
        let (lo, hi) = path
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), p| (l.min(*p), h.max(*p)));
        assert!(
            lo <= -2000.0 && hi >= 2000.0,
            "method {method}: both limits"
        );
    }
    // Method 10 on a cam whose index above it lies beyond the positive limit switch.
    let late = Switches {
        home_low: 1000.0,
        home_high: 1300.0,
        ..sw()
    };
    let (bits, found, _) = home_with(10, 0.0, 40_000, &late);
    assert_eq!(found, None);
    assert_eq!(bits, SW_HOMING_ERROR | SW_TARGET_REACHED);
}
