#!/usr/bin/env python3
"""Hostile-client load on a running rig HTTP server (loopback only), bounded in count and time.

Usage: http_hostile.py [BASE_URL] [PID] [DURATION_S]
  BASE_URL  default http://127.0.0.1:8701 (must be a loopback address)
  PID       the server process, for its RSS (VmRSS) before and after; optional
  DURATION_S how long the hostile clients stay connected (default 10)

Opens, all at once: 20 SSE clients that never read, 20 slow clients that send half a request
head, 10 clients that POST half a body, and (if a done capture exists) 10 download clients that
never read. Meanwhile it times GET /status once every 100 ms and prints p50/max latency, the
status codes seen and the RSS. Then it closes everything and exits.
"""
import ipaddress
import json
import socket
import sys
import time
import urllib.parse
import urllib.request


def rss_kib(pid):
    if not pid:
        return None
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def raw(host, port, data):
    s = socket.create_connection((host, port), timeout=2)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.sendall(data)
    return s


def main():
    base = sys.argv[1] if len(sys.argv) > 1 else "http://127.0.0.1:8701"
    pid = int(sys.argv[2]) if len(sys.argv) > 2 else None
    duration = float(sys.argv[3]) if len(sys.argv) > 3 else 10.0
    u = urllib.parse.urlparse(base)
    host, port = u.hostname, u.port or 80
    addr = socket.gethostbyname(host)
    if not ipaddress.ip_address(addr).is_loopback:
        sys.exit(f"refusing a non-loopback target {addr}")
    hosthdr = f"{host}:{port}".encode()
    rss0 = rss_kib(pid)
    socks, refused = [], 0

    def open_many(n, data):
        nonlocal refused
        for _ in range(n):
            try:
                socks.append(raw(addr, port, data))
            except OSError:
                refused += 1

    open_many(20, b"GET /stream HTTP/1.1\r\nHost: " + hosthdr + b"\r\n\r\n")
    open_many(20, b"GET /status HTTP/1.1\r\nHost: loc")
    open_many(10, b"PATCH /params HTTP/1.1\r\nHost: " + hosthdr
              + b"\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{\"x\"")
    try:
        caps = json.load(urllib.request.urlopen(base + "/captures", timeout=2))["captures"]
        done = [c["id"] for c in caps if c.get("state") == "done"]
    except (OSError, ValueError, KeyError):
        done = []
    if done:
        open_many(10, f"GET /captures/{done[0]}.csv HTTP/1.1\r\nHost: ".encode() + hosthdr
                  + b"\r\n\r\n")
    lat, codes = [], {}
    end = time.monotonic() + duration
    while time.monotonic() < end:
        t0 = time.monotonic()
        try:
            with urllib.request.urlopen(base + "/status", timeout=2) as r:
                r.read()
                code = r.status
        except urllib.error.HTTPError as e:
            code = e.code
        except OSError:
            code = "error"
        lat.append((time.monotonic() - t0) * 1e3)
        codes[code] = codes.get(code, 0) + 1
        time.sleep(0.1)
    rss1 = rss_kib(pid)
    still_open = 0
    for s in socks:
        try:
            s.setblocking(False)
            if s.recv(1, socket.MSG_PEEK) == b"":
                pass
            else:
                still_open += 1
        except BlockingIOError:
            still_open += 1
        except OSError:
            pass
        s.close()
    lat.sort()
    p50 = lat[len(lat) // 2] if lat else float("nan")
    print(f"hostile clients: {len(socks)} opened, {refused} refused at connect, "
          f"{still_open} still open after {duration:.0f} s")
    print(f"/status: {len(lat)} requests, p50 {p50:.1f} ms, max {max(lat or [0]):.1f} ms, "
          f"codes {codes}")
    if pid:
        print(f"RSS: {rss0} KiB before, {rss1} KiB during")


if __name__ == "__main__":
    main()
