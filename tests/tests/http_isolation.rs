//! The control plane cannot starve the cycle (issue 25): in ONE realtime run, windows of
//! hostile HTTP load alternate with windows of none: 40 clients that download a capture's CSV
//! and never read, or 500 clients that open the live stream and never read. Each cycle is
//! attributed by its deadline on CLOCK_MONOTONIC (capture column `deadline_mono_s`) to its
//! window, so the machine's own noise (other builds beside the test) falls on both sides alike.
//!
//! Judged against the same run: the missed-feedback rate under each load stays within 0.1
//! percentage point of the no-load windows' (each side without its single worst window, so
//! that one burst of host noise does not decide), and target-rt's RSS under load stays within
//! 5 MiB of its RSS before the first load; and an operator's `GET /status` (one per window,
//! median over the windows) is answered within 200 ms under each load. The wake-latency p99 is printed, not judged: on
//! this shared 2-core machine a neighbour's burst moves it by more than 10 % between 1 s windows
//! (tests/bench/http_hostile_interleaved.py measures it over longer runs; docs/http-api.md).
//!
//! Realtime and root-only in spirit (SCHED_FIFO, mlockall): without the privileges the run is
//! still made, just without them.

use std::io::Write;
use std::net::{SocketAddr, TcpStream};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rig_tests::{bin, free_addr, private_bus, scratch, try_http, Csv, Proc, HOST_TOLERANT};

/// Seconds on CLOCK_MONOTONIC, the clock of the capture's `deadline_mono_s`.
fn mono_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

/// A connection that sent `request` and will never read: its receive buffer is made small
/// (before connecting, so the window never opens) so that the server's data backs up.
fn non_reader(addr: SocketAddr, request: &[u8]) -> Option<TcpStream> {
    // SAFETY: plain socket calls on a descriptor this function owns until it is wrapped.
    let fd = unsafe { libc::socket(libc::AF_INET, libc::SOCK_STREAM, 0) };
    if fd < 0 {
        return None;
    }
    let small: libc::c_int = 4096;
    let sa = libc::sockaddr_in {
        sin_family: libc::AF_INET as libc::sa_family_t,
        sin_port: addr.port().to_be(),
        sin_addr: libc::in_addr {
            s_addr: u32::from_ne_bytes([127, 0, 0, 1]),
        },
        sin_zero: [0; 8],
    };
    // SAFETY: valid pointers and lengths for setsockopt / connect; fd is wrapped (and so
    // closed) right after.
    let ok = unsafe {
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_RCVBUF,
            (&small as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        );
        libc::connect(
            fd,
            (&sa as *const libc::sockaddr_in).cast(),
            std::mem::size_of::<libc::sockaddr_in>() as libc::socklen_t,
        ) == 0
    };
    // SAFETY: fd is an open socket owned by nobody else.
    let mut s = unsafe { <TcpStream as std::os::fd::FromRawFd>::from_raw_fd(fd) };
    if !ok {
        return None;
    }
    let _ = s.set_write_timeout(Some(Duration::from_secs(1)));
    s.write_all(request).ok()?;
    Some(s)
}

#[derive(Clone, Copy, PartialEq, Debug)]
enum Load {
    Off,
    Downloads,
    Streams,
}

/// Missed feedback (per cent of axis-cycles not fresh) over `windows` of one kind, without
/// the worst window; and the wake-latency p99 (us) over all of them.
fn judge(cap: &Csv, windows: &[(f64, f64, Load)], load: Load) -> (f64, f64, usize) {
    let dl = cap.col("deadline_mono_s");
    let running = cap.col("running");
    let wake = cap.col("wake_latency_us");
    let fresh: Vec<Vec<f64>> = cap
        .header
        .iter()
        .filter(|h| h.ends_with(".fresh"))
        .map(|h| cap.col(h))
        .collect();
    assert!(!fresh.is_empty(), "no *.fresh columns in {:?}", cap.header);
    let mut per_window = Vec::new();
    let mut lat = Vec::new();
    for &(w0, w1, l) in windows.iter().filter(|w| w.2 == load) {
        let (mut missed, mut all) = (0usize, 0usize);
        for i in 0..dl.len() {
            if running[i] != 1.0 || dl[i] < w0 + 0.05 || dl[i] >= w1 {
                continue;
            }
            lat.push(wake[i]);
            for f in &fresh {
                all += 1;
                missed += usize::from(f[i] < 0.5);
            }
        }
        assert!(all > 0, "{l:?} window {w0:.3}..{w1:.3}: no running cycle");
        per_window.push((missed, all));
    }
    // Without the worst window.
    per_window.sort_by(|a, b| (a.0 * b.1).cmp(&(b.0 * a.1)));
    per_window.pop();
    let (m, a) = per_window
        .iter()
        .fold((0, 0), |acc, w| (acc.0 + w.0, acc.1 + w.1));
    lat.sort_by(f64::total_cmp);
    let p99 = lat
        .get((lat.len() as f64 * 0.99) as usize)
        .copied()
        .unwrap_or(f64::NAN);
    (100.0 * m as f64 / a.max(1) as f64, p99, lat.len())
}

#[test]
fn hostile_http_clients_do_not_move_the_cycle_or_the_memory() {
    let dir = scratch("http-isolation");
    let bus = private_bus();
    let http = free_addr();
    let cap_path = dir.join("capture.csv");
    let _plant = Proc(
        Command::new(bin("plant-emulator"))
            .args(["--bus", &bus, "--mode", "realtime", "--rt-priority", "70"])
            .args(["--http", "off", "--idle-exit-s", "3"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("starting plant-emulator"),
    );
    std::thread::sleep(Duration::from_millis(300));
    let mut target = Proc(
        Command::new(bin("target-rt"))
            .args(["--bus", &bus, "--mode", "realtime", "--rt-priority", "80"])
            .args(["--duration", "45", "--http", &http.to_string()])
            .args(["--capture", cap_path.to_str().unwrap()])
            .args(HOST_TOLERANT)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("starting target-rt"),
    );
    let pid = target.0.id();
    // Running, then a done capture of every signal (5000 rows, ~3.5 MB of CSV).
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        let phase = try_http(http, "GET", "/status", None)
            .and_then(|(_, b)| serde_json::from_str::<serde_json::Value>(&b).ok())
            .and_then(|v| v["phase"].as_str().map(str::to_owned));
        if phase.as_deref() == Some("run") {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "target-rt never reached its run phase"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let (_, sigs) = try_http(http, "GET", "/signals", None).expect("GET /signals");
    let names: Vec<serde_json::Value> = serde_json::from_str::<serde_json::Value>(&sigs)
        .expect("signals JSON")
        .as_array()
        .expect("a signal list")
        .iter()
        .map(|s| s["name"].clone())
        .collect();
    let req = serde_json::json!({"signals": names, "length": 5000});
    let (code, body) = try_http(http, "POST", "/captures", Some(&req)).expect("POST /captures");
    assert_eq!(code, 201, "{body}");
    let id = serde_json::from_str::<serde_json::Value>(&body).expect("id JSON")["id"]
        .as_u64()
        .expect("capture id");
    let deadline = Instant::now() + Duration::from_secs(15);
    while !try_http(http, "GET", &format!("/captures/{id}"), None)
        .is_some_and(|(_, b)| b.contains("\"done\""))
    {
        assert!(Instant::now() < deadline, "capture {id} never done");
        std::thread::sleep(Duration::from_millis(100));
    }
    // RSS before any load: the maximum over a second.
    let mut rss_before = 0;
    for _ in 0..20 {
        rss_before = rss_before.max(rss_kib(pid).expect("target-rt's RSS"));
        std::thread::sleep(Duration::from_millis(50));
    }
    let download = format!("GET /captures/{id}.csv HTTP/1.1\r\nHost: {http}\r\n\r\n");
    let stream = format!("GET /stream?decimation=1 HTTP/1.1\r\nHost: {http}\r\n\r\n");
    let plan = [Load::Off, Load::Downloads, Load::Off, Load::Streams];
    let mut windows = Vec::new();
    let (mut rss_dl, mut rss_sse) = (0u64, 0u64);
    let mut opened = [0usize; 2];
    let mut operator = Vec::new();
    for i in 0..24 {
        let load = plan[i % plan.len()];
        let w0 = mono_s();
        let started = Instant::now();
        let socks: Vec<TcpStream> = match load {
            Load::Off => Vec::new(),
            Load::Downloads => (0..40)
                .filter_map(|_| non_reader(http, download.as_bytes()))
                .collect(),
            Load::Streams => (0..500)
                .filter_map(|_| non_reader(http, stream.as_bytes()))
                .collect(),
        };
        // The operator: one GET /status on a new connection, 300 ms into the window.
        std::thread::sleep(Duration::from_millis(300).saturating_sub(started.elapsed()));
        let t0 = Instant::now();
        let answered = try_http(http, "GET", "/status", None).is_some_and(|(c, _)| c == 200);
        let ms = if answered {
            t0.elapsed().as_secs_f64() * 1e3
        } else {
            f64::INFINITY
        };
        operator.push((load, ms));
        match load {
            Load::Downloads => opened[0] += socks.len(),
            Load::Streams => opened[1] += socks.len(),
            Load::Off => {}
        }
        while started.elapsed() < Duration::from_millis(1000) {
            let r = rss_kib(pid).unwrap_or(0);
            match load {
                Load::Downloads => rss_dl = rss_dl.max(r),
                Load::Streams => rss_sse = rss_sse.max(r),
                Load::Off => {}
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        drop(socks);
        windows.push((w0, mono_s(), load));
    }
    // Let target-rt finish its run; the capture is complete then.
    let end = Instant::now() + Duration::from_secs(60);
    while target.0.try_wait().ok().flatten().is_none() {
        assert!(Instant::now() < end, "target-rt did not finish");
        std::thread::sleep(Duration::from_millis(50));
    }
    let cap = Csv::read(&cap_path);
    let (off, off_p99, n_off) = judge(&cap, &windows, Load::Off);
    let (dl, dl_p99, n_dl) = judge(&cap, &windows, Load::Downloads);
    let (sse, sse_p99, n_sse) = judge(&cap, &windows, Load::Streams);
    let median_ms = |l: Load| {
        let mut v: Vec<f64> = operator.iter().filter(|o| o.0 == l).map(|o| o.1).collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    let (op_off, op_dl, op_sse) = (
        median_ms(Load::Off),
        median_ms(Load::Downloads),
        median_ms(Load::Streams),
    );
    eprintln!("operator GET /status median ms: off {op_off:.1}, downloads {op_dl:.1}, streams {op_sse:.1}");
    eprintln!(
        "missed feedback %: off {off:.3} ({n_off} cycles), 40 non-reading downloads {dl:.3} ({n_dl}), \
         500 non-reading streams {sse:.3} ({n_sse}); wake p99 us: off {off_p99:.1}, downloads \
         {dl_p99:.1}, streams {sse_p99:.1}; RSS KiB: before {rss_before}, downloads {rss_dl}, \
         streams {rss_sse}; connections opened: {opened:?}"
    );
    // The load was applied (a stream client refused by the cap may fail its first write).
    assert!(
        opened[0] >= 6 * 40 - 6 && opened[1] >= 6 * 250,
        "{opened:?}"
    );
    assert!(
        dl - off <= 0.1,
        "non-reading downloads: missed feedback {dl:.3} % vs {off:.3} % without load"
    );
    assert!(
        sse - off <= 0.1,
        "non-reading streams: missed feedback {sse:.3} % vs {off:.3} % without load"
    );
    // The control plane itself stays usable: before issue 25 the HTTP thread spent its time
    // formatting 1.4 MiB chunks nobody read (median /status 0.5 s under this load).
    assert!(
        op_dl <= 200.0 && op_sse <= 200.0,
        "operator's /status: {op_dl:.1} ms under downloads, {op_sse:.1} ms under streams"
    );
    assert!(
        rss_dl <= rss_before + 5 * 1024,
        "downloads: RSS {rss_dl} KiB vs {rss_before} KiB before"
    );
    assert!(
        rss_sse <= rss_before + 5 * 1024,
        "streams: RSS {rss_sse} KiB vs {rss_before} KiB before"
    );
}
