//! Prints the Kalman observer's derived model for the rig's nominal axis and stated noise
//! figures: `cargo run -p rig-estimation --example kalman_gain -- [BANDWIDTH_HZ [COUNTS]]`.

use rig_estimation::{KalmanModel, KalmanNoise, KalmanParams};

fn main() {
    let mut args = std::env::args().skip(1);
    let mut noise = KalmanNoise::rig_default();
    if let Some(b) = args.next().and_then(|a| a.parse().ok()) {
        noise.force_bandwidth_hz = b;
    }
    if let Some(c) = args.next().and_then(|a| a.parse().ok()) {
        noise.encoder_counts_per_rev = c;
    }
    let n = 60.0;
    let p = KalmanParams {
        ktn: 0.32 * 1.03,
        gear_ratio: n,
        j_joint: 1.017 / (n * n) * 0.95 * n * n,
        lever_m: 0.55,
        period_s: 1e-3,
        noise,
    };
    let t0 = std::time::Instant::now();
    match KalmanModel::derive(&p) {
        Ok(m) => {
            let dt = t0.elapsed();
            println!("noise figures: {noise:?}");
            println!(
                "J = {:.4} kg·m², quantum q = {:.3e} rad, R = q²/12 = {:.3e} rad²",
                p.j_joint,
                p.angle_quantum(),
                m.r
            );
            println!(
                "gain K = [{:.5e}, {:.5e}, {:.5e}]",
                m.gain[0], m.gain[1], m.gain[2]
            );
            println!(
                "63 % step time {:?} samples, predicted torque std {:.4} N·m ({:.4} N), {} Riccati iterations in {:.1} us",
                m.time_constant_samples(),
                m.predicted_torque_std(),
                m.predicted_torque_std() / p.lever_m,
                m.iterations,
                dt.as_secs_f64() * 1e6
            );
        }
        Err(e) => eprintln!("error: {e}"),
    }
}
