//! What runs on the cycle thread at an axis start and in the feedback supervision allocates
//! nothing: `StartParams::blend_for` (up to `BLEND_MAX_GROWTHS` growths of a sampled check,
//! once per axis start) over every kind of reference, and the master's feedback-loss window,
//! counted by a global allocator while armed.

use rig_rt::alloc_count::{self, CountingAlloc};
use target_rt::app::StartParams;
use target_rt::master::loss_window::{LossWindow, LOSS_WINDOW_CYCLES};
use target_rt::reference::{Reference, SweepPlan};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

fn references() -> [Reference; 4] {
    let mut velocities = [0.0; 16];
    let mut cruise = [0.0; 16];
    for (k, (v, c)) in velocities.iter_mut().zip(cruise.iter_mut()).enumerate() {
        *v = if k % 2 == 0 { 0.05 } else { -0.05 } * (1 + k / 2) as f64;
        *c = 1.0;
    }
    [
        Reference::Hold { theta: 0.3 },
        Reference::Sine {
            amplitude: 0.2,
            period_s: 16.0,
            hold_after_s: f64::INFINITY,
        },
        // Faster than the start limits: the blend grows to its bound.
        Reference::Sine {
            amplitude: 0.5,
            period_s: 2.0,
            hold_after_s: f64::INFINITY,
        },
        Reference::Sweep(SweepPlan {
            velocities,
            cruise,
            count: 16,
            ramp_s: 0.2,
            pause_s: 0.3,
        }),
    ]
}

#[test]
fn the_start_blend_sizing_does_not_allocate() {
    let start = StartParams::default();
    let refs = references();
    let (counts, blends) = alloc_count::count(|| {
        let mut blends = [0.0f64; 4 * 17];
        for (i, reference) in refs.iter().enumerate() {
            for k in -8..=8i32 {
                let theta0 = 0.05 * f64::from(k);
                blends[i * 17 + (k + 8) as usize] = start.blend_for(reference, theta0, 0.5);
            }
        }
        blends
    });
    assert_eq!(counts.allocations, 0, "{counts:?}");
    // The work counted is real: every blend is sized, and a start far from a fast trajectory
    // takes longer than one on it.
    assert!(
        blends.iter().all(|b| b.is_finite() && *b > 0.0),
        "{blends:?}"
    );
    let fast = &blends[2 * 17..3 * 17];
    assert!(fast[0] > fast[8], "{fast:?}");
}

#[test]
fn the_feedback_loss_window_does_not_allocate() {
    let (counts, (missed_half, exceeded, after_clear)) = alloc_count::count(|| {
        let mut w = LossWindow::new();
        let mut exceeded = false;
        for k in 0..4 * LOSS_WINDOW_CYCLES {
            // Every other cycle missed, then three in four.
            let missed = if k < 2 * LOSS_WINDOW_CYCLES {
                k % 2 == 0
            } else {
                k % 4 != 0
            };
            w.push(missed);
            if k == 2 * LOSS_WINDOW_CYCLES - 1 {
                assert!(!w.exceeds(0.5));
            }
            exceeded |= w.exceeds(0.5);
        }
        let missed = w.missed();
        w.clear();
        (missed, exceeded, w.missed())
    });
    assert_eq!(counts.allocations, 0, "{counts:?}");
    assert_eq!(missed_half, LOSS_WINDOW_CYCLES * 3 / 4);
    assert!(exceeded);
    assert_eq!(after_clear, 0);
}
