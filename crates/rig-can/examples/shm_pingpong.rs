//! The shared-memory bus's ceiling (tests/bench/timing.sh): two processes, FRAMES frames each
//! way per round trip over `shm://NAME` through [`rig_can::shm::ShmBus`] alone (no CANopen,
//! no plant), each receive spinning up to SPIN_US before it sleeps on the futex, as the rig's
//! lockstep `--busy-poll-us` does.
//!
//! ```text
//! shm_pingpong NAME SECONDS [SPIN_US [FRAMES]]
//! ```
//! prints `{"round_trips": N, "seconds": S, "per_s": R, "frames": F, "spin_us": U}` like
//! tests/bench/pingpong.c.

use std::process::{Command, ExitCode};
use std::time::{Duration, Instant};

use rig_can::shm::ShmBus;
use rig_can::{CanBus, CanFrame, Outbox};

fn usage() -> ExitCode {
    eprintln!("usage: shm_pingpong NAME SECONDS [SPIN_US [FRAMES]]");
    ExitCode::from(2)
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("--echo") {
        return echo(&args[2..]);
    }
    if args.len() < 3 || args.len() > 5 {
        return usage();
    }
    let (Ok(seconds), Ok(spin_us), Ok(frames)) = (
        args[2].parse::<f64>(),
        args.get(3).map_or(Ok(0), |s| s.parse::<u64>()),
        args.get(4).map_or(Ok(1), |s| s.parse::<usize>()),
    ) else {
        return usage();
    };
    if !(1..=64).contains(&frames) || seconds.is_nan() || seconds <= 0.0 {
        return usage();
    }
    match ping(&args[1], seconds, spin_us, frames) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("shm_pingpong: {e}");
            ExitCode::from(1)
        }
    }
}

fn outbox(frames: usize, id: u16) -> Outbox {
    let mut out = Outbox::default();
    for i in 0..frames {
        if let Ok(f) = CanFrame::new(id + i as u16, &[i as u8; 8]) {
            out.push(f);
        }
    }
    out
}

fn ping(name: &str, seconds: f64, spin_us: u64, frames: usize) -> Result<(), String> {
    let mut bus = ShmBus::open(name).map_err(|e| e.to_string())?;
    bus.set_busy_poll(Duration::from_micros(spin_us));
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut child = Command::new(exe)
        .args(["--echo", name, &spin_us.to_string(), &frames.to_string()])
        .spawn()
        .map_err(|e| e.to_string())?;
    let out = outbox(frames, 0x200);
    // Handshake: the echo side is up once it answers one round.
    let up = Instant::now();
    let mut ready = false;
    while up.elapsed() < Duration::from_secs(10) {
        bus.send_outbox(&out);
        if let Ok(Some(_)) = bus.recv_timeout(Duration::from_millis(20)) {
            ready = true;
            break;
        }
    }
    if !ready {
        let _ = child.kill();
        return Err("the echo process did not answer".into());
    }
    std::thread::sleep(Duration::from_millis(50));
    while let Ok(Some(_)) = bus.try_recv() {}
    let start = Instant::now();
    let mut trips = 0u64;
    'run: while start.elapsed().as_secs_f64() < seconds {
        bus.send_outbox(&out);
        for _ in 0..frames {
            match bus.recv_timeout(Duration::from_secs(1)) {
                Ok(Some(_)) => {}
                _ => break 'run,
            }
        }
        trips += 1;
    }
    let secs = start.elapsed().as_secs_f64();
    // The empty frame id 0x7FF tells the echo side to stop.
    if let Ok(stop) = CanFrame::new(0x7FF, &[]) {
        let _ = bus.send(&stop);
    }
    let _ = child.wait();
    println!(
        "{{\"round_trips\": {trips}, \"seconds\": {secs:.6}, \"per_s\": {:.1}, \"frames\": {frames}, \"spin_us\": {spin_us}}}",
        trips as f64 / secs
    );
    Ok(())
}

fn echo(args: &[String]) -> ExitCode {
    let (Some(name), Some(Ok(spin_us)), Some(Ok(frames))) = (
        args.first(),
        args.get(1).map(|s| s.parse::<u64>()),
        args.get(2).map(|s| s.parse::<usize>()),
    ) else {
        return usage();
    };
    let Ok(mut bus) = ShmBus::open(name) else {
        return ExitCode::from(1);
    };
    bus.set_busy_poll(Duration::from_micros(spin_us));
    let out = outbox(frames, 0x300);
    let mut got = 0usize;
    loop {
        match bus.recv_timeout(Duration::from_secs(5)) {
            Ok(Some(r)) if r.frame.id() == 0x7FF => return ExitCode::SUCCESS,
            Ok(Some(_)) => {
                got += 1;
                if got == frames {
                    got = 0;
                    bus.send_outbox(&out);
                }
            }
            _ => return ExitCode::from(1),
        }
    }
}
