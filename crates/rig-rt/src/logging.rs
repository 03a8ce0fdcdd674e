//! The binaries' log: `tracing` events (the HTTP audit lines, connection limits, token-file
//! warnings) as text on stderr.
//!
//! Only the async side emits events (the cycle threads never log); a line is written on the
//! thread that emits it. The `log` facade is not bridged (tracing-subscriber without its
//! `tracing-log` feature): a dependency's `log` call stays a no-op (`tests/logging.rs`). Filter: `RUST_LOG` (e.g. `RUST_LOG=rig_http::audit=info,warn`), else
//! `info`.

use tracing_subscriber::EnvFilter;

/// The filter used when `RUST_LOG` is unset or unreadable.
pub const DEFAULT_FILTER: &str = "info";

/// Installs the process-wide subscriber. Not RT-safe; call once at the start of `main`, before
/// any thread is started. An invalid `RUST_LOG` is reported on stderr and the default used; a
/// second call (a subscriber already installed) changes nothing.
pub fn init() {
    let filter = match std::env::var("RUST_LOG") {
        Ok(spec) if !spec.trim().is_empty() => EnvFilter::try_new(&spec).unwrap_or_else(|e| {
            eprintln!("warning: RUST_LOG={spec:?} ignored ({e}); logging at {DEFAULT_FILTER}");
            EnvFilter::new(DEFAULT_FILTER)
        }),
        _ => EnvFilter::new(DEFAULT_FILTER),
    };
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .try_init();
}
