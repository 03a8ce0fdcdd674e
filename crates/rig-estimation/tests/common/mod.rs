//! The observer the allocation tests run: the rig's axis (Kt 0.33, 60:1, 0.97 kg·m², 0.55 m
//! lever, 1 ms) with the given friction model and the rig's default noise.

use rig_estimation::{FrictionModel, KalmanNoise, KalmanObserver, KalmanParams};

pub fn rig_observer(model: FrictionModel) -> KalmanObserver {
    KalmanObserver::new(
        KalmanParams {
            ktn: 0.33,
            gear_ratio: 60.0,
            j_joint: 0.97,
            lever_m: 0.55,
            period_s: 1e-3,
            noise: KalmanNoise::rig_default(),
        },
        model,
    )
    .unwrap()
}
