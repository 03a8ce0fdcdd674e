"""HTTP client of one process (target-rt or plant-emulator): read, write, capture."""

from __future__ import annotations

import json
import math
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, Iterator, List, Mapping, Optional, Sequence

import numpy as np


class HttpError(RuntimeError):
    """A request the process refused or could not answer (status, body)."""

    def __init__(self, status: int, body: str, url: str) -> None:
        super().__init__(f"{url}: HTTP {status}: {body}")
        self.status = status
        self.body = body
        self.url = url


@dataclass(frozen=True)
class WriteResult:
    """The reply to a parameter write: the new version and where it is in force.

    ``applied_cycle`` is target-rt's capture ``cycle`` (or the plant's SYNC index) from which the
    values hold; ``None`` when nothing changed or the cycle is not running.
    """

    version: int
    applied: str
    applied_cycle: Optional[int]
    applied_time_s: Optional[float]
    changed: List[str]


@dataclass
class Capture:
    """A finished capture: ``time_s`` and ``cycle`` arrays, one array per signal."""

    time_s: np.ndarray
    cycle: np.ndarray
    data: Dict[str, np.ndarray]
    status: Dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, signal: str) -> np.ndarray:
        return self.data[signal]

    def to_pandas(self) -> Any:
        """A pandas DataFrame indexed by time (needs pandas)."""
        import pandas as pd  # optional dependency

        df = pd.DataFrame({k: v for k, v in self.data.items()})
        df.insert(0, "cycle", self.cycle)
        df.index = pd.Index(self.time_s, name="time_s")
        return df


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


class Process:
    """One process's HTTP control plane (``http://127.0.0.1:8701`` for target-rt,
    ``:8702`` for plant-emulator by default).

    >>> target = Process("http://127.0.0.1:8701")   # doctest: +SKIP
    >>> target.write(kp_pos=20).applied_cycle        # doctest: +SKIP
    6824
    """

    def __init__(self, base_url: str, token: Optional[str] = None, timeout: float = 10.0) -> None:
        self.base_url = base_url.rstrip("/")
        self.token = token
        self.timeout = timeout

    # -- plumbing -------------------------------------------------------------------------

    def _request(self, method: str, path: str, body: Any = None, raw: bool = False) -> Any:
        url = self.base_url + path
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(url, data=data, method=method)
        if data is not None:
            req.add_header("Content-Type", "application/json")
        if self.token:
            req.add_header("Authorization", f"Bearer {self.token}")
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as r:
                text = r.read().decode()
        except urllib.error.HTTPError as e:
            raise HttpError(e.code, e.read().decode(errors="replace"), url) from None
        except (urllib.error.URLError, OSError) as e:
            raise HttpError(0, str(e), url) from None
        if raw:
            return text
        return json.loads(text) if text else None

    # -- read / write ---------------------------------------------------------------------

    def status(self) -> Dict[str, Any]:
        """``GET /status``: phase, cycles, counters, drives (NMT and CiA 402 state), stop reason."""
        return self._request("GET", "/status")

    def drives(self) -> List[Dict[str, Any]]:
        """The drives' states from ``/status`` (target-rt)."""
        return list(self.status().get("drives", []))

    def param_info(self) -> List[Dict[str, Any]]:
        """Every parameter with its type, unit, range, default and current value."""
        return list(self._request("GET", "/params")["params"])

    def version(self) -> int:
        """The current parameter version."""
        return int(self._request("GET", "/params")["version"])

    def read(self, *names: str) -> Any:
        """One parameter's value (``read("kp_pos")``) or a dict of several (all without names).

        Unknown names raise ``KeyError`` naming the known ones.
        """
        values = {p["name"]: p["value"] for p in self.param_info()}
        for n in names:
            if n not in values:
                raise KeyError(f"unknown parameter {n!r}; known: {', '.join(sorted(values))}")
        if len(names) == 1:
            return values[names[0]]
        return {n: values[n] for n in names} if names else values

    def write(self, values: Optional[Mapping[str, Any]] = None, *, if_match: Optional[int] = None,
              **kw: Any) -> WriteResult:
        """``PATCH /params``: validated as a whole, in force from the cycle the reply names."""
        batch = dict(values or {}, **kw)
        path = "/params"
        if if_match is not None:
            # The API's optimistic lock (docs/http-api.md) is an If-Match header; urllib needs a Request.
            url = self.base_url + path
            req = urllib.request.Request(url, data=json.dumps(batch).encode(), method="PATCH")
            req.add_header("Content-Type", "application/json")
            req.add_header("If-Match", f"\"{if_match}\"")
            if self.token:
                req.add_header("Authorization", f"Bearer {self.token}")
            try:
                with urllib.request.urlopen(req, timeout=self.timeout) as r:
                    reply = json.loads(r.read().decode())
            except urllib.error.HTTPError as e:
                raise HttpError(e.code, e.read().decode(errors="replace"), url) from None
        else:
            reply = self._request("PATCH", path, batch)
        return WriteResult(
            version=int(reply["version"]),
            applied=str(reply.get("applied", "")),
            applied_cycle=reply.get("applied_cycle"),
            applied_time_s=reply.get("applied_time_s"),
            changed=list(reply.get("changed", [])),
        )

    def signals(self) -> List[str]:
        """The live signals' names (``GET /signals``)."""
        return [s["name"] for s in self._request("GET", "/signals")]

    # -- live signals ---------------------------------------------------------------------

    def stream(self, signals: Sequence[str], decimation: int = 1) -> Iterator[Dict[str, Any]]:
        """Live samples from ``/stream`` (SSE): dicts with ``cycle``, ``time_s`` and each signal."""
        url = f"{self.base_url}/stream?signals={','.join(signals)}&decimation={int(decimation)}"
        req = urllib.request.Request(url)
        if self.token:
            req.add_header("Authorization", f"Bearer {self.token}")
        try:
            resp = urllib.request.urlopen(req, timeout=self.timeout)
        except urllib.error.HTTPError as e:
            raise HttpError(e.code, e.read().decode(errors="replace"), url) from None
        with resp:
            event = ""
            for line in resp:
                s = line.decode().rstrip("\r\n")
                if s.startswith("event:"):
                    event = s[6:].strip()
                elif s.startswith("data:") and event == "sample":
                    d = json.loads(s[5:])
                    sample = {"cycle": d["cycle"], "time_s": d["time_s"]}
                    sample.update({n: _num(v) for n, v in zip(signals, d["values"])})
                    yield sample

    def wait_until(self, condition: Callable[[Dict[str, float]], bool], signals: Sequence[str],
                   timeout: float = 10.0, decimation: int = 1) -> Dict[str, Any]:
        """Blocks until ``condition(sample)`` holds on a live sample; returns that sample.

        ``TimeoutError`` after ``timeout`` seconds (checked at each sample).
        """
        deadline = time.monotonic() + timeout
        for sample in self.stream(signals, decimation):
            if condition(sample):
                return sample
            if time.monotonic() > deadline:
                break
        raise TimeoutError(f"condition not met on {list(signals)} within {timeout} s")

    def capture(self, signals: Sequence[str], length: int, decimation: int = 1,
                trigger: Optional[Mapping[str, Any]] = None, pre_trigger: int = 0,
                timeout: float = 60.0) -> Capture:
        """Arms a capture (``POST /captures``), waits until it is done and fetches it.

        ``trigger``: ``{"signal": ..., "level": ..., "edge": "rising"|"falling"|"either"}``.
        """
        body: Dict[str, Any] = {"signals": list(signals), "length": int(length),
                                "decimation": int(decimation)}
        if trigger is not None:
            body["trigger"] = dict(trigger)
            body["pre_trigger"] = int(pre_trigger)
        cid = self._request("POST", "/captures", body)["id"]
        deadline = time.monotonic() + timeout
        while True:
            st = self._request("GET", f"/captures/{cid}")
            if st.get("state") == "done":
                break
            if time.monotonic() > deadline:
                raise TimeoutError(f"capture {cid} not done within {timeout} s: {st}")
            time.sleep(0.02)
        d = self._request("GET", f"/captures/{cid}.json")
        return Capture(
            time_s=np.asarray(d["time_s"], dtype=float),
            cycle=np.asarray(d["cycle"], dtype=np.int64),
            data={k: np.asarray([_num(x) for x in v], dtype=float) for k, v in d["data"].items()},
            status=d.get("status", {}),
        )

    # -- faults (plant-emulator) -----------------------------------------------------------

    def inject_drive_fault(self, node: int, emcy_code: int) -> WriteResult:
        """plant-emulator: faults drive ``node`` with EMCY ``emcy_code`` (one shot)."""
        return self.write(fault_drive_node=int(node), fault_drive_emcy_code=int(emcy_code))

    def inject(self, **fault_params: Any) -> WriteResult:
        """plant-emulator: sets ``fault_*`` parameters (``inject(fault_stall_ms=5)``)."""
        bad = [k for k in fault_params if not (k.startswith("fault_") or k == "tpdo_drop_probability")]
        if bad:
            raise KeyError(f"not fault parameters: {bad}")
        return self.write(fault_params)
