//! The rig's HTTP control plane, generic over the process.
//!
//! A process implements [`ControlPlane`] (status, metrics, signal list), builds its
//! [`rig_params::ParamChannel`] and a [`CaptureHub`] (whose [`SampleSink`] goes to the cycle
//! thread), wraps them in an [`AppState`] and serves [`router`] with `axum::serve`:
//!
//! ```no_run
//! # use std::sync::Arc;
//! # async fn demo<C: rig_http::ControlPlane, P: rig_params::ParamSet>(control: C, params: P,
//! #     signals: Vec<rig_http::SignalInfo>) -> std::io::Result<()> {
//! let addr: std::net::SocketAddr = "127.0.0.1:8080".parse().unwrap();
//! let access = rig_http::AccessPolicy::for_bind(addr, std::env::var("RIG_TOKEN").ok())
//!     .map_err(std::io::Error::other)?;
//! let ch = rig_params::ParamChannel::new(params);
//! let (hub, _sink) = rig_http::CaptureHub::new(signals, 4096); // _sink: to the cycle thread
//! hub.spawn_drain(std::time::Duration::from_millis(10));
//! let state = Arc::new(rig_http::AppState::new(control, ch.handle, hub, access, "target-rt"));
//! let listener = tokio::net::TcpListener::bind(addr).await?;
//! axum::serve(listener, rig_http::router(state)).await
//! # }
//! ```
//!
//! See `docs/http-api.md` for the endpoints and status codes.

mod access;
mod api;
mod capture;
pub mod cli;
mod foxglove;
mod host;
mod openapi;
mod page;
pub mod prometheus;
pub mod server;

pub use access::{AccessError, AccessPolicy, AuthError};
pub use api::{
    csp_for, router, ApiError, AppState, ControlPlane, HttpLimits, ViewPane, CSP, MAX_BODY_BYTES,
    MAX_HEADER_BYTES, MAX_STREAM_DECIMATION, MAX_URI_BYTES,
};
pub use capture::{
    CaptureError, CaptureHub, CaptureLimits, CaptureRequest, CaptureState, CaptureStatus, Edge,
    RecordingStatus, SampleBlock, SampleSink, SignalInfo, SinkError, TriggerSpec,
};
pub use cli::{HttpArgs, Started, SAMPLE_RING_RECORDS};
pub use foxglove::{MAX_RATE_HZ as FOXGLOVE_MAX_RATE_HZ, SUBPROTOCOL as FOXGLOVE_SUBPROTOCOL};
pub use host::{peer_origin, HostError, HostPolicy, LocalAddr};
pub use openapi::{openapi_document, ROUTES};
pub use server::{
    serve, HttpOptions, HttpOptionsError, HttpServer, ServeError, TlsFiles, TOKEN_ENV,
};

#[cfg(test)]
mod tests;
