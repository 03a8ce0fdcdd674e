"""Starting a private plant-emulator + target-rt pair on its own bus port."""

from __future__ import annotations

import os
import pathlib
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from typing import Any, Dict, List, Mapping, Optional, Sequence

from .client import HttpError, Process


class RigError(RuntimeError):
    """The pair could not be started or did not behave."""


def find_binary(name: str) -> pathlib.Path:
    """``$PLANT_BIN`` / ``$TARGET_BIN``, else ``$CARGO_TARGET_DIR/{debug,release}/NAME``, else
    ``target/{debug,release}/NAME`` of the checkout, else ``PATH``."""
    var = {"plant-emulator": "PLANT_BIN", "target-rt": "TARGET_BIN"}.get(name)
    if var and os.environ.get(var):
        return pathlib.Path(os.environ[var])
    roots = []
    if os.environ.get("CARGO_TARGET_DIR"):
        roots.append(pathlib.Path(os.environ["CARGO_TARGET_DIR"]))
    roots.append(pathlib.Path(__file__).resolve().parents[2] / "target")
    for root in roots:
        for profile in ("debug", "release"):
            p = root / profile / name
            if p.exists():
                return p
    found = shutil.which(name)
    if found:
        return pathlib.Path(found)
    raise RigError(f"{name} not found: build it (cargo build -p plant-emulator -p target-rt) or set {var}")


def free_port() -> int:
    """A loopback TCP port nobody listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _bus_port() -> int:
    # UDP multicast on loopback: a port private to this pair (probe a free TCP port's number).
    return 30000 + free_port() % 20000


class Rig:
    """A plant-emulator and a target-rt on a private UDP bus on loopback.

    ``mode`` is ``"lockstep"`` (deterministic; the plant steps on target-rt's SYNC) or
    ``"realtime"``. ``duration_s`` bounds target-rt's run (``None``: until :meth:`stop`).
    ``target_set`` / ``plant_args`` / ``target_args`` pass parameters and flags through.

    >>> with Rig(duration_s=5) as rig:                     # doctest: +SKIP
    ...     rig.target.write(kp_pos=20)
    ...     cap = rig.target.capture(["x.theta", "x.theta_ref"], length=1000)
    """

    def __init__(self, mode: str = "lockstep", duration_s: Optional[float] = None, seed: int = 1,
                 load_x: Optional[str] = None, load_y: Optional[str] = None,
                 target_set: Optional[Mapping[str, Any]] = None,
                 plant_args: Sequence[str] = (), target_args: Sequence[str] = (),
                 workdir: Optional[os.PathLike] = None) -> None:
        if mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode {mode!r}: lockstep or realtime")
        self.mode = mode
        self.duration_s = duration_s
        self.seed = seed
        self.load_x, self.load_y = load_x, load_y
        self.target_set = dict(target_set or {})
        self.plant_args, self.target_args = list(plant_args), list(target_args)
        self.workdir = pathlib.Path(workdir) if workdir else pathlib.Path(tempfile.mkdtemp(prefix="rig-"))
        self.bus = f"udp://239.74.163.2:{_bus_port()}"
        self.plant_port, self.target_port = free_port(), free_port()
        self.plant = Process(f"http://127.0.0.1:{self.plant_port}")
        self.target = Process(f"http://127.0.0.1:{self.target_port}")
        self._plant: Optional[subprocess.Popen] = None
        self._target: Optional[subprocess.Popen] = None
        self._logs: List[Any] = []

    @property
    def truth_path(self) -> pathlib.Path:
        return self.workdir / "truth.csv"

    @property
    def capture_path(self) -> pathlib.Path:
        return self.workdir / "capture.csv"

    @property
    def report_path(self) -> pathlib.Path:
        return self.workdir / "report.json"

    def _log(self, name: str) -> Any:
        f = open(self.workdir / name, "wb")
        self._logs.append(f)
        return f

    def start(self, timeout: float = 20.0) -> "Rig":
        """Starts the plant, waits for its HTTP, starts target-rt, waits for the run phase."""
        plant = [str(find_binary("plant-emulator")), "--bus", self.bus, "--mode", self.mode,
                 "--rt-priority", "0", "--seed", str(self.seed), "--idle-exit-s", "3",
                 "--truth", str(self.truth_path), "--http", f"127.0.0.1:{self.plant_port}"]
        if self.load_x:
            plant += ["--load-x", self.load_x]
        if self.load_y:
            plant += ["--load-y", self.load_y]
        self._plant = subprocess.Popen(plant + self.plant_args, stdin=subprocess.DEVNULL,
                                       stdout=subprocess.DEVNULL, stderr=self._log("plant.log"))
        self._wait(lambda: self.plant.status(), timeout, "plant-emulator's HTTP")
        target = [str(find_binary("target-rt")), "--bus", self.bus, "--mode", self.mode,
                  "--rt-priority", "0", "--http", f"127.0.0.1:{self.target_port}",
                  "--capture", str(self.capture_path), "--report", str(self.report_path)]
        if self.duration_s is not None:
            target += ["--duration", str(self.duration_s)]
        for k, v in self.target_set.items():
            target += ["--set", f"{k}={v}"]
        self._target = subprocess.Popen(target + self.target_args, stdin=subprocess.DEVNULL,
                                        stdout=self._log("target.log"), stderr=subprocess.STDOUT)
        self._wait(lambda: self.target.status()["phase"] == "run" or None, timeout,
                   "target-rt's run phase")
        return self

    def _wait(self, probe: Any, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for p, name in ((self._plant, "plant-emulator"), (self._target, "target-rt")):
                if p is not None and p.poll() is not None:
                    raise RigError(f"{name} exited ({p.returncode}) while waiting for {what}; "
                                   f"see {self.workdir}")
            try:
                if probe():
                    return
            except (HttpError, KeyError):
                pass
            time.sleep(0.02)
        raise RigError(f"timed out waiting for {what}; see {self.workdir}")

    def signal_target(self, sig: int = signal.SIGTERM) -> None:
        """Sends target-rt a signal (SIGTERM: a controlled stop)."""
        if self._target is not None:
            self._target.send_signal(sig)

    def wait(self, timeout: float = 60.0) -> Dict[str, Any]:
        """Waits for target-rt to end; returns ``{"exit_code": ..., "report": {...} or None}``."""
        if self._target is None:
            raise RigError("not started")
        try:
            code = self._target.wait(timeout)
        except subprocess.TimeoutExpired:
            raise RigError(f"target-rt still running after {timeout} s") from None
        import json

        report = None
        if self.report_path.exists():
            report = json.loads(self.report_path.read_text())
        return {"exit_code": code, "report": report}

    def stop(self) -> None:
        """Ends both processes (target-rt with SIGTERM, a controlled stop, then the plant)."""
        for p in (self._target, self._plant):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        for f in self._logs:
            f.close()
        self._logs.clear()

    def __enter__(self) -> "Rig":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()
