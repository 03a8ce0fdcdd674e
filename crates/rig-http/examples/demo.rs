//! A demo process on loopback: a fake 1 kHz cycle (sine and ramp signals, one gain parameter)
//! behind the full router. Run: `cargo run -p rig-http --example demo -- 127.0.0.1:8080`.

use rig_http::{AccessPolicy, AppState, CaptureHub, ControlPlane, SignalInfo};
use rig_params::{ParamChannel, ParamError, ParamSet, ParamSpec, ParamType, ParamValue};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

static SCHEMA: &[ParamSpec] = &[ParamSpec {
    name: "amplitude",
    ty: ParamType::F64,
    unit: "1",
    min: Some(0.0),
    max: Some(10.0),
    default: ParamValue::F64(1.0),
    description: "Sine amplitude",
    writable_while_running: true,
}];

#[derive(Clone)]
struct Params {
    amplitude: f64,
}

impl ParamSet for Params {
    fn schema() -> &'static [ParamSpec] {
        SCHEMA
    }
    fn get(&self, name: &str) -> Option<ParamValue> {
        (name == "amplitude").then_some(ParamValue::F64(self.amplitude))
    }
    fn set(&mut self, name: &str, v: &ParamValue) -> Result<(), ParamError> {
        match (name, v.as_f64()) {
            ("amplitude", Some(x)) => {
                self.amplitude = x;
                Ok(())
            }
            _ => Err(ParamError::UnknownName {
                name: name.to_owned(),
            }),
        }
    }
}

fn signals() -> Vec<SignalInfo> {
    vec![
        SignalInfo::new("sine", "1", "amplitude * sin(2 pi t)"),
        SignalInfo::new("ramp", "s", "time modulo 1 s"),
    ]
}

struct Demo {
    cycles: Arc<AtomicU64>,
}

impl ControlPlane for Demo {
    fn status(&self) -> serde_json::Value {
        serde_json::json!({"process": "demo", "cycles": self.cycles.load(Ordering::Relaxed)})
    }
    fn metrics_text(&self) -> String {
        format!(
            "# TYPE demo_cycles_total counter\ndemo_cycles_total {}\n",
            self.cycles.load(Ordering::Relaxed)
        )
    }
    fn signals(&self) -> Vec<SignalInfo> {
        signals()
    }
}

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let addr: std::net::SocketAddr = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "127.0.0.1:8080".into())
        .parse()?;
    let access = AccessPolicy::for_bind(addr, std::env::var("RIG_TOKEN").ok())?;
    let ch = ParamChannel::new(Params { amplitude: 1.0 });
    let (hub, mut sink) = CaptureHub::new(signals(), 4096);
    let cycles = Arc::new(AtomicU64::new(0));
    let (mut cycle_end, mut current, counter) = (ch.cycle_end, ch.initial, cycles.clone());
    std::thread::spawn(move || {
        cycle_end.start(&mut current);
        let t0 = std::time::Instant::now();
        for n in 0u64.. {
            let t = n as f64 * 1e-3;
            cycle_end.apply_pending(&mut current, n, t);
            let sine = current.amplitude * (2.0 * std::f64::consts::PI * t).sin();
            let _ = sink.push(n, t, &[sine, t % 1.0]);
            counter.store(n + 1, Ordering::Relaxed);
            let next = t0 + Duration::from_millis(n + 1);
            std::thread::sleep(next.saturating_duration_since(std::time::Instant::now()));
        }
    });
    hub.spawn_drain(Duration::from_millis(10));
    let state = Arc::new(AppState::new(
        Demo { cycles },
        ch.handle,
        hub,
        access,
        "demo",
    ));
    let listener = tokio::net::TcpListener::bind(addr).await?;
    println!("serving on http://{addr}/");
    axum::serve(listener, rig_http::router(state)).await?;
    Ok(())
}
