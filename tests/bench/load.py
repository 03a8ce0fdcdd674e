#!/usr/bin/env python3
"""Bounded HTTP load on loopback: GET /status at a fixed rate on one keep-alive connection,
plus one SSE stream of every signal (/stream, decimation 1) read as fast as it comes.

Usage: load.py BASE_URL RATE_PER_S DURATION_S   (BASE_URL like http://127.0.0.1:8701)
Prints one JSON line with what was done.
"""
import http.client
import json
import sys
import threading
import time
import urllib.parse


def stream_reader(host, port, stop, counts):
    conn = http.client.HTTPConnection(host, port, timeout=5)
    conn.request("GET", "/stream?decimation=1")
    resp = conn.getresponse()
    while not stop.is_set():
        line = resp.fp.readline()
        if not line:
            break
        if line.startswith(b"event: sample"):
            counts["sse_samples"] += 1
    conn.close()


def main():
    base, rate, duration = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
    u = urllib.parse.urlparse(base)
    if u.hostname not in ("127.0.0.1", "localhost", "::1"):
        sys.exit("load.py: loopback only")
    counts = {"status_ok": 0, "status_err": 0, "sse_samples": 0, "late": 0}
    stop = threading.Event()
    t = threading.Thread(target=stream_reader, args=(u.hostname, u.port, stop, counts), daemon=True)
    t.start()
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=5)
    period = 1.0 / rate
    t0 = time.monotonic()
    k = 0
    while True:
        due = t0 + k * period
        now = time.monotonic()
        if due - t0 >= duration:
            break
        if due > now:
            time.sleep(due - now)
        else:
            counts["late"] += 1
        try:
            conn.request("GET", "/status")
            r = conn.getresponse()
            r.read()
            counts["status_ok" if r.status == 200 else "status_err"] += 1
        except (OSError, http.client.HTTPException):
            counts["status_err"] += 1
            conn.close()
            conn = http.client.HTTPConnection(u.hostname, u.port, timeout=5)
        k += 1
    stop.set()
    counts["elapsed_s"] = round(time.monotonic() - t0, 3)
    print(json.dumps(counts))


if __name__ == "__main__":
    main()
