#!/usr/bin/env python3
"""HTTP load vs the cycle, interleaved in ONE realtime run: the load (GET /status at RATE/s on a
keep-alive connection plus one SSE stream of every signal at full rate) is switched on and off
every WINDOW seconds; each cycle is attributed, by its deadline on CLOCK_MONOTONIC (the
capture's deadline_mono_s, the same clock as Python's time.monotonic), to a load-on or load-off
window (the first 50 ms after each switch are dropped). Neighbours' noise on a shared machine
then hits both sides alike, which separate runs cannot promise.

Usage: http_load_interleaved.py PLANT_BIN TARGET_BIN [DURATION_S=20] [RATE=200] [WINDOW_S=0.5] [CPU]
Loopback only; both processes on a private UDP multicast port.
"""
import csv
import http.client
import json
import os
import random
import socket
import subprocess
import sys
import tempfile
import threading
import time


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def pct(values, q):
    if not values:
        return float("nan")
    v = sorted(values)
    return v[min(len(v) - 1, max(0, int(round(q * len(v) + 0.5)) - 1))]


def start_rig(plant, target, bus, port, capture, run_s, pin):
    """Starts plant-emulator and target-rt in realtime on `bus` (target-rt's HTTP on `port`,
    its capture to `capture`, running `run_s` seconds); returns the (plant, target) processes."""
    p = subprocess.Popen([plant, "--bus", bus, "--mode", "realtime", "--rt-priority", "70",
                          "--http", "off", "--idle-exit-s", "2", *pin],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(0.3)
    t = subprocess.Popen([target, "--bus", bus, "--mode", "realtime", "--rt-priority", "80",
                          "--duration", str(run_s), "--http", f"127.0.0.1:{port}",
                          "--capture", capture, *pin],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return p, t


def wait_running(port, timeout_s=10):
    """Polls target-rt's /status until its phase is `run` (or the timeout passes)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=1)
            c.request("GET", "/status")
            if json.loads(c.getresponse().read()).get("phase") == "run":
                return
        except (OSError, http.client.HTTPException, ValueError):
            pass
        time.sleep(0.05)


def load_window(port, rate, until):
    """GET /status at `rate` and one SSE stream until time.monotonic() >= until."""
    stop = threading.Event()

    def sse():
        try:
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=2)
            c.request("GET", "/stream?decimation=1")
            r = c.getresponse()
            while not stop.is_set():
                if not r.fp.readline():
                    break
            c.close()
        except (OSError, http.client.HTTPException):
            pass

    t = threading.Thread(target=sse, daemon=True)
    t.start()
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=2)
    ok = 0
    k = 0
    t0 = time.monotonic()
    while True:
        due = t0 + k / rate
        if due >= until:
            break
        now = time.monotonic()
        if due > now:
            time.sleep(due - now)
        try:
            conn.request("GET", "/status")
            r = conn.getresponse()
            r.read()
            ok += r.status == 200
        except (OSError, http.client.HTTPException):
            conn.close()
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=2)
        k += 1
    stop.set()
    conn.close()
    t.join(timeout=2)
    return ok


def main():
    plant, target = sys.argv[1], sys.argv[2]
    duration = float(sys.argv[3]) if len(sys.argv) > 3 else 20.0
    rate = float(sys.argv[4]) if len(sys.argv) > 4 else 200.0
    window = float(sys.argv[5]) if len(sys.argv) > 5 else 0.5
    cpu = sys.argv[6] if len(sys.argv) > 6 else None
    work = tempfile.mkdtemp(prefix="http-interleaved-")
    bus = f"udp://239.74.163.2:{46500 + random.randrange(400)}"
    port = free_port()
    cap = os.path.join(work, "capture.csv")
    pin = ["--cpu", cpu] if cpu is not None else []
    p, t = start_rig(plant, target, bus, port, cap, duration + 3, pin)
    try:
        wait_running(port)
        windows = []
        start = time.monotonic()
        i = 0
        status_ok = 0
        while time.monotonic() - start < duration:
            w0 = time.monotonic()
            w1 = w0 + window
            on = i % 2 == 1
            if on:
                status_ok += load_window(port, rate, w1)
            else:
                time.sleep(max(0.0, w1 - time.monotonic()))
            windows.append((w0, time.monotonic(), on))
            i += 1
        t.wait(timeout=duration + 30)
    finally:
        for proc in (t, p):
            if proc.poll() is None:
                proc.terminate()
        p.wait(timeout=10)
    rows = list(csv.DictReader(open(cap)))
    lat = {True: [], False: []}
    for r in rows:
        if r["running"] != "1":
            continue
        d = float(r["deadline_mono_s"])
        for w0, w1, on in windows:
            if w0 + 0.05 <= d < w1:
                lat[on].append(float(r["wake_latency_us"]))
                break
    off, on = lat[False], lat[True]
    print(f"one realtime run, {duration:.0f} s, load switched every {window} s "
          f"(GET /status at {rate:.0f}/s + 1 SSE stream, every signal, every cycle)"
          + (f", cycles pinned to CPU {cpu}" if cpu is not None else ""))
    print(f"cycles attributed: load off {len(off)}, load on {len(on)}; /status answered {status_ok}")
    print(f"{'wake latency us':18}{'off':>10}{'on':>10}{'ratio':>8}")
    for name, q in [("p50", 0.5), ("p99", 0.99), ("p99.9", 0.999)]:
        a, b = pct(off, q), pct(on, q)
        print(f"{name:18}{a:10.1f}{b:10.1f}{b / a if a > 0 else float('nan'):8.2f}")
    a, b = max(off, default=float("nan")), max(on, default=float("nan"))
    print(f"{'max':18}{a:10.1f}{b:10.1f}{b / a if a > 0 else float('nan'):8.2f}")


if __name__ == "__main__":
    main()
