//! `rigcan`: dump or send CAN frames on any bus URL (candump / cansend style).
//!
//! ```text
//! rigcan dump --bus udp://239.74.163.2:43113 [--count N] [--timeout-ms T]
//! rigcan send --bus udp://239.74.163.2:43113 123#DEADBEEF [1ABCDEF0#00 123#R ...]
//! ```

use std::io::Write;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use rig_can::text::{format_candump, parse_cansend, CANSEND_SYNTAX};
use rig_can::url::ACCEPTED_FORMS;
use rig_can::{open_bus, BusUrl, CanBus, DEFAULT_BUS_URL};

#[derive(Parser)]
#[command(
    name = "rigcan",
    version,
    about = "Dump or send CAN frames on a rig bus"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Print received frames like candump, one per line.
    Dump {
        /// Bus URL: udp://GROUP:PORT (IPv6 group in brackets; ?iface=ADDR for a non-loopback interface) or socketcan:IFNAME.
        #[arg(long, default_value = DEFAULT_BUS_URL)]
        bus: String,
        /// Exit after this many frames (exit status 2 if the timeout comes first).
        #[arg(long)]
        count: Option<u64>,
        /// Exit after this many milliseconds in total.
        #[arg(long)]
        timeout_ms: Option<u64>,
    },
    /// Send frames given in cansend syntax (123#DEADBEEF, 1ABCDEF0#00.11, 123#R).
    Send {
        /// Bus URL: udp://GROUP:PORT (IPv6 group in brackets; ?iface=ADDR for a non-loopback interface) or socketcan:IFNAME.
        #[arg(long, default_value = DEFAULT_BUS_URL)]
        bus: String,
        /// One or more frames, sent in order.
        #[arg(required = true)]
        frames: Vec<String>,
    },
}

fn open(bus: &str) -> Result<Box<dyn CanBus>> {
    let url: BusUrl = bus
        .parse()
        .with_context(|| format!("bad --bus (accepted forms: {ACCEPTED_FORMS})"))?;
    open_bus(&url).with_context(|| format!("cannot open {url}"))
}

fn dump(bus: &str, count: Option<u64>, timeout_ms: Option<u64>) -> Result<ExitCode> {
    let mut bus = open(bus)?;
    // Tells scripts and tests that we are listening before they send.
    eprintln!("rigcan: listening on {}", bus.describe());
    let deadline = timeout_ms.map(|t| Instant::now() + Duration::from_millis(t));
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut seen = 0u64;
    while count.is_none_or(|c| seen < c) {
        let wait = match deadline {
            Some(d) => {
                let left = d.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    break;
                }
                left.min(Duration::from_millis(200))
            }
            None => Duration::from_millis(200),
        };
        if let Some(rx) = bus.recv_timeout(wait)? {
            writeln!(out, "{}", format_candump(&rx.frame))?;
            out.flush()?;
            seen += 1;
        }
    }
    let stats = bus.stats();
    if stats.rx_rejected > 0 {
        eprintln!(
            "rigcan: {} undecodable datagrams skipped",
            stats.rx_rejected
        );
    }
    match count {
        Some(c) if seen < c => {
            eprintln!("rigcan: timed out after {seen} of {c} frames");
            Ok(ExitCode::from(2))
        }
        _ => Ok(ExitCode::SUCCESS),
    }
}

fn send(bus: &str, frames: &[String]) -> Result<ExitCode> {
    // Parse everything first: a typo must not leave half the frames sent.
    let parsed = frames
        .iter()
        .map(|s| {
            parse_cansend(s).with_context(|| format!("bad frame {s:?}; expected {CANSEND_SYNTAX}"))
        })
        .collect::<Result<Vec<_>>>()?;
    let mut bus = open(bus)?;
    for (f, text) in parsed.iter().zip(frames) {
        bus.send(f).with_context(|| format!("sending {text}"))?;
    }
    if bus.stats().tx_frames != parsed.len() as u64 {
        bail!("sent {} of {} frames", bus.stats().tx_frames, parsed.len());
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.cmd {
        Cmd::Dump {
            bus,
            count,
            timeout_ms,
        } => dump(bus, *count, *timeout_ms),
        Cmd::Send { bus, frames } => send(bus, frames),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("rigcan: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
