//! Helpers for the two-process integration tests: find the built binaries, pick a private UDP
//! port per test, start the plant and the target, and read their CSV output. [`run::Rig`]
//! builds both processes' command lines; [`restarts`] is the restart series on one plant;
//! [`http`] the HTTP API as the tests use it.

pub mod http;
pub mod restarts;
pub mod run;

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU16, Ordering};
use std::time::{Duration, Instant};

/// Niceness of the two-process tests' processes where permitted ([`raise_priority`]).
pub const TEST_NICE: i32 = -10;

/// The processes of a two-process test stand in for a controller and drives on hardware of
/// their own, which best-effort work on the host does not delay: where permitted (root or
/// CAP_SYS_NICE), the calling thread, and so every process it spawns, runs at nice
/// [`TEST_NICE`] (`RIG_TEST_NICE` overrides it; `0` leaves the priority alone), ahead of
/// programs at nice 0 such as two CPU hogs. The tests' assertions are the same either way.
/// Linux niceness is per thread, so [`bin`] calls this on every lookup, in the thread that
/// then spawns.
///
/// With autogroup scheduling (`/proc/sys/kernel/sched_autogroup_enabled`, on in most
/// distributions) a nice value only ranks threads inside their session's group, and every
/// session's group gets an equal share: hogs started from another terminal would take half
/// the CPUs whatever the tests' nice. So the test session's own group is set to the same
/// nice (`/proc/self/autogroup`, once; it covers every process of this session).
pub fn raise_priority() {
    let nice = std::env::var("RIG_TEST_NICE")
        .ok()
        .and_then(|v| v.parse::<i32>().ok())
        .unwrap_or(TEST_NICE);
    if nice != 0 {
        static AUTOGROUP: std::sync::Once = std::sync::Once::new();
        AUTOGROUP.call_once(|| {
            // Refused without privilege or without autogroup support: nothing changes.
            let _ = std::fs::write("/proc/self/autogroup", nice.to_string());
        });
        // SAFETY: setpriority(PRIO_PROCESS, 0, n) changes the calling thread's niceness only;
        // a refusal (no privilege) leaves it as it was.
        unsafe {
            libc::setpriority(libc::PRIO_PROCESS, 0, nice);
        }
    }
}

/// The nice value of this process's autogroup (`/proc/self/autogroup` reads
/// `/autogroup-N nice K`), or `None` where the kernel has no autogroups.
pub fn autogroup_nice() -> Option<i32> {
    let text = std::fs::read_to_string("/proc/self/autogroup").ok()?;
    text.split_whitespace().last()?.parse().ok()
}

/// Path of a workspace binary: `$<NAME>_BIN` if set, else next to the test executable's
/// target directory (`target/<profile>/<name>`). Build the binaries first
/// (`cargo build -p plant-emulator -p target-rt`).
pub fn bin(name: &str) -> PathBuf {
    raise_priority();
    let var = format!(
        "{}_BIN",
        match name {
            "plant-emulator" => "PLANT",
            "target-rt" => "TARGET",
            other => other,
        }
    );
    if let Ok(p) = std::env::var(&var) {
        return PathBuf::from(p);
    }
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> -> target/<profile>/<name>
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target directory");
    let p = dir.join(name);
    assert!(
        p.exists(),
        "{} not found: build it first with `cargo build -p plant-emulator -p target-rt` (or set {var})",
        p.display()
    );
    p
}

static NEXT_PORT: AtomicU16 = AtomicU16::new(0);

/// A UDP bus URL on a port private to this test (loopback multicast; ports are separated per
/// test process by pid so parallel test binaries do not share a bus).
pub fn private_bus() -> String {
    let base = 44_000 + (std::process::id() % 500) as u16 * 20;
    let n = NEXT_PORT.fetch_add(1, Ordering::SeqCst);
    format!("udp://239.74.163.2:{}", base + n)
}

/// The vendor EDS file whose name starts with `prefix`: from `RIG_EDS_DIR`, else
/// `../shared/data/eds` beside the project (the files are never copied into it).
pub fn vendor_eds(prefix: &str) -> PathBuf {
    let dir = std::env::var_os("RIG_EDS_DIR").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/eds"),
        PathBuf::from,
    );
    std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e} (set RIG_EDS_DIR)", dir.display()))
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(prefix) && n.ends_with(".eds"))
        })
        .unwrap_or_else(|| panic!("no {prefix}*.eds in {}", dir.display()))
}

/// A quirk profile shipped with plant-emulator (`plant-emulator/quirks/NAME`).
pub fn shipped_quirk(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../plant-emulator/quirks")
        .join(name)
}

/// A fresh scratch directory under the system temp dir.
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rig-tests-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch dir");
    d
}

/// A child process killed on drop.
#[derive(Debug)]
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts plant-emulator with `args` (plus `--bus`), stderr inherited.
pub fn start_plant(bus: &str, args: &[&str]) -> Proc {
    let child = Command::new(bin("plant-emulator"))
        .arg("--bus")
        .arg(bus)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("starting plant-emulator");
    Proc(child)
}

/// Runs target-rt to completion with `args` (plus `--bus`); returns (success, stdout, stderr).
pub fn run_target(bus: &str, args: &[&str]) -> (bool, String, String) {
    let out = Command::new(bin("target-rt"))
        .arg("--bus")
        .arg(bus)
        .args(args)
        .output()
        .expect("running target-rt");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Waits for a child to exit by itself (up to `secs`), returning whether it exited 0.
pub fn wait_exit(p: &mut Proc, secs: u64) -> bool {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(secs);
    loop {
        if let Ok(Some(status)) = p.0.try_wait() {
            return status.success();
        }
        if std::time::Instant::now() > deadline {
            return false;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// A CSV file as a header and rows of numbers.
#[derive(Debug)]
pub struct Csv {
    /// Column names, in file order.
    pub header: Vec<String>,
    /// Data rows; a cell that is not a number reads as NaN.
    pub rows: Vec<Vec<f64>>,
}

impl Csv {
    /// Reads a numeric CSV file.
    pub fn read(path: &Path) -> Csv {
        let text =
            std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let mut lines = text.lines();
        let header = lines
            .next()
            .unwrap_or_default()
            .split(',')
            .map(str::to_string)
            .collect();
        let rows = lines
            .map(|l| {
                l.split(',')
                    .map(|v| v.parse::<f64>().unwrap_or(f64::NAN))
                    .collect()
            })
            .collect();
        Csv { header, rows }
    }

    /// The plant truth's rows written at a SYNC (`sync_event` = 1), without the rows the
    /// plant wrote on its own clock while the master was silent.
    pub fn sync_rows(mut self) -> Csv {
        if let Some(i) = self.header.iter().position(|h| h == "sync_event") {
            self.rows.retain(|r| r.get(i) == Some(&1.0));
        }
        self
    }

    /// The column named `name`.
    pub fn col(&self, name: &str) -> Vec<f64> {
        let i = self
            .header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name} in {:?}", self.header));
        self.rows.iter().map(|r| r[i]).collect()
    }
}

/// Realtime on a shared, loaded test host: wake latencies of several ms happen (other builds
/// run beside the tests), which the default supervision rightly treats as a stall. These tests
/// are about the stop and the loss reports, so they widen the timing supervision: drive SYNC
/// timeout 75 ms (0x2120), RPDO deadline 100 ms, heartbeat consumer time 500 ms, stall budget
/// 50 periods, no overrun limit, feedback loss up to 50 %.
pub const HOST_TOLERANT: [&str; 12] = [
    "--set",
    "consumer_time_ms=500",
    "--set",
    "sync_timeout_periods=75",
    "--set",
    "stall_budget_periods=50",
    "--set",
    "max_consecutive_overruns=0",
    "--set",
    "rpdo_deadline_periods=100",
    "--set",
    "max_feedback_loss_rate=0.5",
];

/// Reads a JSON run report (`--report`); panics if it is missing or not JSON.
pub fn report(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("report")).expect("report JSON")
}

/// Starts target-rt with `args` (plus `--bus`), stdout and stderr piped for [`finish`].
pub fn spawn_target(bus: &str, args: &[&str]) -> Proc {
    let child = Command::new(bin("target-rt"))
        .arg("--bus")
        .arg(bus)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting target-rt");
    Proc(child)
}

/// Waits up to `secs` for a [`spawn_target`] process to exit (panics after) and returns its
/// exit code (-1 if killed by a signal), stdout and stderr.
pub fn finish(mut p: Proc, secs: u64) -> (i32, String, String) {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        if let Ok(Some(_)) = p.0.try_wait() {
            break;
        }
        assert!(Instant::now() < deadline, "target-rt did not exit");
        std::thread::sleep(Duration::from_millis(20));
    }
    let child = std::mem::replace(
        &mut p.0,
        Command::new("true").spawn().expect("placeholder process"),
    );
    let out = child.wait_with_output().expect("target-rt output");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Waits until the capture has `rows` rows with `running` = 1 (or panics after `secs`, or
/// as soon as `target` exits first: with its exit status and output, which say why).
pub fn wait_running(target: &mut Proc, capture: &Path, rows: usize, secs: u64) {
    let deadline = Instant::now() + Duration::from_secs(secs);
    let running_rows = || {
        std::fs::read_to_string(capture).map_or(0, |text| {
            text.lines()
                .skip(1)
                .filter(|l| l.split(',').nth(3) == Some("1"))
                .count()
        })
    };
    loop {
        let running = running_rows();
        if running >= rows {
            return;
        }
        if let Ok(Some(status)) = target.0.try_wait() {
            if running_rows() >= rows {
                return;
            }
            let mut out = String::new();
            for pipe in [
                target
                    .0
                    .stdout
                    .take()
                    .map(|p| Box::new(p) as Box<dyn std::io::Read>),
                target
                    .0
                    .stderr
                    .take()
                    .map(|p| Box::new(p) as Box<dyn std::io::Read>),
            ]
            .into_iter()
            .flatten()
            {
                let mut pipe = pipe;
                let _ = pipe.read_to_string(&mut out);
            }
            panic!("target-rt exited ({status}) after {running} of {rows} running cycles:\n{out}");
        }
        assert!(
            Instant::now() < deadline,
            "target-rt never ran {rows} cycles in {secs} s ({running} so far)"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// True for a CiA 402 statusword in OPERATION ENABLED.
pub fn operation_enabled(sw: f64) -> bool {
    (sw as u16) & 0x6F == 0x27
}

/// Asserts that every axis of the truth's last row is safe: brake engaged, no current
/// command, not OPERATION ENABLED.
pub fn assert_safe_at_end(t: &Csv) {
    let last = t.rows.len().checked_sub(1).expect("truth rows");
    for a in ["x", "y"] {
        let sw = t.col(&format!("{a}.statusword"))[last];
        assert!(!operation_enabled(sw), "{a}: still enabled at the end");
        assert_eq!(
            t.col(&format!("{a}.brake_engaged"))[last],
            1.0,
            "{a}: brake"
        );
        assert_eq!(
            t.col(&format!("{a}.target_current_a"))[last],
            0.0,
            "{a}: current"
        );
    }
}

/// Sends `sig` (a name such as `TERM`, `STOP`) to process `pid` with kill(1); true if it was
/// delivered.
pub fn send_signal(pid: u32, sig: &str) -> bool {
    Command::new("kill")
        .args([&format!("-{sig}"), &pid.to_string()])
        .status()
        .is_ok_and(|s| s.success())
}

/// A free loopback port (bound and released; the child binds it right after).
pub fn free_addr() -> std::net::SocketAddr {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("binding a loopback port");
    l.local_addr().expect("the bound port's address")
}

/// One HTTP/1.1 request with `Connection: close` (a JSON body if given): the status and the
/// body; `None` if the server is not reachable or the answer is not HTTP.
pub fn try_http(
    addr: std::net::SocketAddr,
    method: &str,
    path: &str,
    body: Option<&serde_json::Value>,
) -> Option<(u16, String)> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect_timeout(&addr, Duration::from_secs(2)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
    let payload = body.map(|b| b.to_string()).unwrap_or_default();
    let mut req = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    if body.is_some() {
        req.push_str(&format!(
            "Content-Type: application/json\r\nContent-Length: {}\r\n",
            payload.len()
        ));
    }
    req.push_str("\r\n");
    req.push_str(&payload);
    s.write_all(req.as_bytes()).ok()?;
    let mut raw = String::new();
    s.read_to_string(&mut raw).ok()?;
    let (head, body) = raw.split_once("\r\n\r\n")?;
    let status = head.split_whitespace().nth(1)?.parse().ok()?;
    Some((status, body.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// With privilege the session's autogroup takes the tests' nice (else hogs in another
    /// session keep half the CPUs); without it nothing changes.
    #[test]
    fn raise_priority_lifts_the_session_group_where_permitted() {
        let Some(before) = autogroup_nice() else {
            // No autogroups in this kernel: niceness alone ranks the threads.
            raise_priority();
            assert_eq!(autogroup_nice(), None);
            return;
        };
        let want = std::env::var("RIG_TEST_NICE")
            .ok()
            .and_then(|v| v.parse::<i32>().ok())
            .unwrap_or(TEST_NICE);
        // SAFETY: geteuid has no preconditions.
        let root = unsafe { libc::geteuid() } == 0;
        let before = if root && want != 0 {
            // Start from a group at nice 0 (scripts/test.sh has already raised this session's
            // group), so that the assertion below sees raise_priority's own write.
            std::fs::write("/proc/self/autogroup", "0").expect("root sets its autogroup");
            assert_eq!(autogroup_nice(), Some(0));
            0
        } else {
            before
        };
        raise_priority();
        let expected = if want == 0 {
            before
        } else if root {
            want
        } else {
            before.max(want)
        };
        assert_eq!(autogroup_nice(), Some(expected));
    }
}
