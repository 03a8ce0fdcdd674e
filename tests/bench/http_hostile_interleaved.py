#!/usr/bin/env python3
"""Hostile HTTP clients vs the cycle and the memory, interleaved in ONE realtime run.

Every WINDOW seconds the hostile load is switched on or off. On: CLIENTS (500) clients ask
for a live stream and never read it, 20 send half a request head, 10 half a PATCH body,
DOWNLOADS (40) download a 5000-row capture's CSV and never read, and a writer sends PATCHes
with foreign IP-literal origins (http://203.0.113.5, http://10.0.0.1, http://[2001:db8::1],
http://0.0.0.0) as fast as they are answered. Off: all of them closed. Throughout, an
operator times GET /status every 50 ms, and target-rt's RSS (VmRSS) is sampled every 50 ms.
Each cycle is attributed by its deadline on CLOCK_MONOTONIC (capture column deadline_mono_s)
to an on or off window (the first 50 ms after a switch are dropped), so a neighbour's noise
hits both sides alike.

Prints side by side (off, on, ratio): the cycle's missed feedback (per cent of axis-cycles
whose feedback was not fresh, capture columns *.fresh), wake latency p50 / p99 / p99.9 / max,
the RSS max, the operator's /status latency p50 / max and its status codes, and the status
codes the foreign-origin writes got; writes them as JSON with --json FILE.

Usage: http_hostile_interleaved.py PLANT_BIN TARGET_BIN [DURATION_S=20] [WINDOW_S=1.0]
       [--clients N] [--downloads N] [--no-origin-writes] [--json FILE] [--cpu N]
Loopback only; both processes on a private UDP multicast port.
"""
import argparse
import csv
import http.client
import json
import os
import random
import socket
import tempfile
import threading
import time

from http_load_interleaved import free_port, pct, start_rig, wait_running


def rss_kib(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def raw(port, data):
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.settimeout(1)
    s.connect(("127.0.0.1", port))
    s.sendall(data)
    return s


def hostile_open(port, clients, capture_id, downloads):
    host = f"127.0.0.1:{port}".encode()
    socks, refused = [], 0
    plan = [(clients, b"GET /stream?decimation=1 HTTP/1.1\r\nHost: " + host + b"\r\n\r\n"),
            (20, b"GET /status HTTP/1.1\r\nHost: loc"),
            (10, b"PATCH /params HTTP/1.1\r\nHost: " + host
             + b"\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{\"x\"")]
    if capture_id is not None:
        plan.append((downloads, f"GET /captures/{capture_id}.csv HTTP/1.1\r\nHost: ".encode()
                     + host + b"\r\n\r\n"))
    for n, data in plan:
        for _ in range(n):
            try:
                socks.append(raw(port, data))
            except OSError:
                refused += 1
    return socks, refused


def operator(port, stop, samples):
    """GET /status every 50 ms on a new connection: (monotonic time, latency ms, code)."""
    while not stop.is_set():
        t0 = time.monotonic()
        try:
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=3)
            c.request("GET", "/status")
            r = c.getresponse()
            r.read()
            code = r.status
            c.close()
        except (OSError, http.client.HTTPException):
            code = "error"
        samples.append((t0, (time.monotonic() - t0) * 1e3, code))
        time.sleep(0.05)


FOREIGN_ORIGINS = ["http://203.0.113.5", "http://10.0.0.1", "http://[2001:db8::1]",
                   "http://0.0.0.0"]


def origin_writer(port, on, stop, codes):
    """While `on` is set: PATCH /params with a foreign IP-literal Origin, one after another."""
    i = 0
    while not stop.is_set():
        if not on.is_set():
            time.sleep(0.01)
            continue
        origin = FOREIGN_ORIGINS[i % len(FOREIGN_ORIGINS)]
        i += 1
        try:
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=2)
            c.request("PATCH", "/params", b'{}',
                      {"Content-Type": "application/json", "Origin": origin})
            r = c.getresponse()
            r.read()
            code = str(r.status)
            c.close()
        except (OSError, http.client.HTTPException):
            code = "error"
        codes[code] = codes.get(code, 0) + 1
        time.sleep(0.002)


def rss_sampler(pid, stop, samples):
    while not stop.is_set():
        v = rss_kib(pid)
        if v is not None:
            samples.append((time.monotonic(), v))
        time.sleep(0.05)


def side(windows, t, on):
    for w0, w1, o in windows:
        if w0 + 0.05 <= t < w1:
            return o is on
    return False


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("plant")
    ap.add_argument("target")
    ap.add_argument("duration", nargs="?", type=float, default=20.0)
    ap.add_argument("window", nargs="?", type=float, default=1.0)
    ap.add_argument("--clients", type=int, default=500)
    ap.add_argument("--downloads", type=int, default=40)
    ap.add_argument("--no-origin-writes", action="store_true")
    ap.add_argument("--json")
    ap.add_argument("--cpu", help="pin both cycles to this CPU (their HTTP runtimes keep off it)")
    a = ap.parse_args()
    work = tempfile.mkdtemp(prefix="http-hostile-")
    bus = f"udp://239.74.163.2:{46900 + random.randrange(80)}"
    port = free_port()
    cap = os.path.join(work, "capture.csv")
    pin = ["--cpu", a.cpu] if a.cpu is not None else []
    p, t = start_rig(a.plant, a.target, bus, port, cap, a.duration + 11, pin)
    stop = threading.Event()
    writes_on = threading.Event()
    origin_codes = {}
    ops, rss = [], []
    threads = []
    try:
        wait_running(port)
        # A done capture for the non-reading downloads (5000 rows of every signal, ~3.5 MB of
        # CSV: far more than the socket buffers take).
        capture_id = None
        try:
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=2)
            c.request("GET", "/signals")
            names = [sig["name"] for sig in json.loads(c.getresponse().read())]
            c.request("POST", "/captures", json.dumps({"signals": names, "length": 5000}),
                      {"Content-Type": "application/json"})
            capture_id = json.loads(c.getresponse().read()).get("id")
        except (OSError, http.client.HTTPException, ValueError, KeyError, TypeError):
            pass
        time.sleep(6.0)
        threads = [threading.Thread(target=operator, args=(port, stop, ops), daemon=True),
                   threading.Thread(target=rss_sampler, args=(t.pid, stop, rss), daemon=True)]
        if not a.no_origin_writes:
            threads.append(threading.Thread(target=origin_writer,
                                            args=(port, writes_on, stop, origin_codes),
                                            daemon=True))
        for th in threads:
            th.start()
        windows, opened, refused_at_connect = [], 0, 0
        start = time.monotonic()
        i = 0
        while time.monotonic() - start < a.duration:
            w0 = time.monotonic()
            on = i % 2 == 1
            socks = []
            if on:
                socks, refused = hostile_open(port, a.clients, capture_id, a.downloads)
                opened += len(socks)
                refused_at_connect += refused
                writes_on.set()
            time.sleep(max(0.0, w0 + a.window - time.monotonic()))
            writes_on.clear()
            for s in socks:
                s.close()
            windows.append((w0, time.monotonic(), on))
            i += 1
        stop.set()
        t.wait(timeout=a.duration + 30)
    finally:
        stop.set()
        for proc in (t, p):
            if proc.poll() is None:
                proc.terminate()
        p.wait(timeout=10)
    rows = list(csv.DictReader(open(cap)))
    fresh_cols = [k for k in (rows[0].keys() if rows else []) if k.endswith(".fresh")]
    lat = {True: [], False: []}
    missed = {True: [0, 0], False: [0, 0]}
    for r in rows:
        if r["running"] != "1":
            continue
        d = float(r["deadline_mono_s"])
        for on in (True, False):
            if side(windows, d, on):
                lat[on].append(float(r["wake_latency_us"]))
                missed[on][0] += sum(1 for k in fresh_cols if float(r[k]) < 0.5)
                missed[on][1] += len(fresh_cols)
    res = {"duration_s": a.duration, "window_s": a.window, "clients": a.clients,
           "downloads": a.downloads, "origin_write_codes": origin_codes,
           "hostile_connections_opened": opened, "refused_at_connect": refused_at_connect,
           "sides": {}}
    for on in (False, True):
        name = "on" if on else "off"
        ol = [ms for t0, ms, _ in ops if side(windows, t0, on)]
        codes = {}
        for t0, _, code in ops:
            if side(windows, t0, on):
                codes[str(code)] = codes.get(str(code), 0) + 1
        rs = [v for t0, v in rss if side(windows, t0, on)]
        res["sides"][name] = {
            "cycles": len(lat[on]),
            "missed_feedback_pct": 100.0 * missed[on][0] / max(1, missed[on][1]),
            "wake_p50_us": pct(lat[on], 0.5), "wake_p99_us": pct(lat[on], 0.99),
            "wake_p999_us": pct(lat[on], 0.999), "wake_max_us": max(lat[on], default=float("nan")),
            "rss_max_kib": max(rs, default=0), "status_p50_ms": pct(ol, 0.5),
            "status_max_ms": max(ol, default=float("nan")), "status_codes": codes,
        }
    off, on = res["sides"]["off"], res["sides"]["on"]
    print(f"one realtime run, {a.duration:.0f} s, hostile load switched every {a.window} s: "
          f"{a.clients} non-reading SSE clients, 20 half heads, 10 half bodies, "
          f"{a.downloads if capture_id is not None else 'no'} non-reading downloads, "
          f"{'no' if a.no_origin_writes else 'foreign-origin'} PATCHes "
          f"({opened} connections opened in all, {refused_at_connect} refused at connect)"
          + (f"; cycles pinned to CPU {a.cpu}" if a.cpu is not None else ""))
    print(f"cycles attributed: off {off['cycles']}, on {on['cycles']}")
    print(f"{'':24}{'off':>10}{'on':>10}{'ratio':>8}")
    for label, key in [("missed feedback %", "missed_feedback_pct"),
                       ("wake latency p50 us", "wake_p50_us"), ("wake latency p99 us", "wake_p99_us"),
                       ("wake latency p99.9 us", "wake_p999_us"), ("wake latency max us", "wake_max_us"),
                       ("RSS max KiB", "rss_max_kib"), ("/status p50 ms", "status_p50_ms"),
                       ("/status max ms", "status_max_ms")]:
        x, y = off[key], on[key]
        ratio = y / x if x and x == x and x > 0 else float("nan")
        print(f"{label:24}{x:10.3f}{y:10.3f}{ratio:8.2f}" if key.startswith("missed")
              else f"{label:24}{x:10.1f}{y:10.1f}{ratio:8.2f}")
    print(f"/status codes: off {off['status_codes']}, on {on['status_codes']}")
    print(f"foreign-origin PATCH codes: {origin_codes}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
