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
    let (bits, found, _) = home(7, 0.0, 100);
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
    let positive = sw();
    let negative = Switches {
        home_edge: -1100.0,
        home_active_below: true,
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
