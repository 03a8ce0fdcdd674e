"""A record that cannot be written (issue 27, item 4): `--record` into a full device stops that
file with a message in the report and on stderr; the run, its CSV records, the other record
files and the drives' safety are as without it (a lockstep run is deterministic: the capture
and the truth are byte-identical to those of the same run without the failing file)."""

import json
import os
import signal
import subprocess

import pytest
from asammdf import MDF
from can import LogReader

from conftest import Child, _ports

GROUP = "239.74.163.2"
CYCLES = 1500


def _run(plant_bin, target_bin, d, full):
    """One lockstep run; with `full`, a record file of each process is /dev/full."""
    d.mkdir()
    prec, trec = [], []
    if full:
        # A symlink gives /dev/full the file name its format comes from.
        # Buffered formats whose header fits the buffer: the error comes mid-run.
        os.symlink("/dev/full", d / "full-plant.log")
        os.symlink("/dev/full", d / "full-target.mf4")
        prec = ["--record", d / "full-plant.log", "--record", d / "plant.mf4"]
        trec = ["--record", d / "full-target.mf4", "--record", d / "target.log"]
    bus = f"udp://{GROUP}:{next(_ports)}"
    plant = Child([plant_bin, "--bus", bus, "--mode", "lockstep", "--idle-exit-s", "5", "--rt-priority", "0",
                   "--http", "off", "--truth", d / "truth.csv", *prec], d, "plant")
    try:
        plant.wait_output("plant-emulator: 2 axes on", timeout=20)
        target = Child([target_bin, "--bus", bus, "--mode", "lockstep", "--cycles", str(CYCLES),
                        "--rt-priority", "0", "--http", "off", "--capture", d / "capture.csv",
                        "--report", d / "report.json", *trec], d, "target")
        code = target.wait(60)
        assert plant.signal(signal.SIGTERM, timeout=20) == 0, plant.stderr()
    finally:
        plant.kill()
    return code, json.loads((d / "report.json").read_text()), target, plant


@pytest.fixture(scope="module")
def runs(plant_bin, target_bin, private_netns, tmp_path_factory):
    d = tmp_path_factory.mktemp("record-errors")
    return _run(plant_bin, target_bin, d / "full", True), _run(plant_bin, target_bin, d / "plain", False), d


def test_a_write_error_stops_that_file_with_a_message_and_the_run_goes_on(runs):
    (code, report, target, plant), (code0, report0, _, _), d = runs
    assert code == code0 == 0, target.stderr()
    assert report["outcome"] == report0["outcome"] and report["stop_reason"] == report0["stop_reason"]
    assert report["cycles"] == report0["cycles"] >= CYCLES and report["run_cycles"] == report0["run_cycles"]
    files = {os.path.basename(f["path"]): f for f in report["record"]["files"]}
    err = files["full-target.mf4"]["error"]
    assert err and "No space left on device" in err and "recording to it stopped" in err, err
    assert files["target.log"]["error"] is None
    assert "rig-record: " in target.stderr() and "full-target.mf4" in target.stderr()
    assert "full-plant.log" in plant.stderr() and "recording to it stopped" in plant.stderr(), plant.stderr()
    assert "record dropped 0 rows, 0 frames" in plant.stderr()
    # The other files hold every frame / row.
    log = list(LogReader(d / "full" / "target.log"))
    assert len(log) == files["target.log"]["frames"] > 3 * CYCLES
    assert report["record"]["dropped_frames"] == 0
    with MDF(d / "full" / "plant.mf4") as mdf:
        n = len(mdf.get("x.theta").samples)
    assert n == len((d / "full" / "truth.csv").read_text().splitlines()) - 1


def test_a_record_that_fails_before_the_run_refuses_the_run(plant_bin, tmp_path):
    # The MCAP's header and run metadata overflow the write buffer at once: the error comes
    # at the start, and the process refuses to run rather than run without the asked record.
    os.symlink("/dev/full", tmp_path / "full.mcap")
    r = subprocess.run([str(plant_bin), "--bus", f"udp://{GROUP}:{next(_ports)}", "--mode", "lockstep",
                        "--http", "off", "--record", str(tmp_path / "full.mcap")],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode != 0
    assert "full.mcap" in r.stderr and "error" in r.stderr, r.stderr


def test_the_capture_and_the_truth_are_those_of_the_run_without_it(runs):
    _, _, d = runs
    assert (d / "full" / "capture.csv").read_bytes() == (d / "plain" / "capture.csv").read_bytes()
    # The truth up to the shorter one: after the master's end the plant runs until its SIGTERM,
    # however long the host takes to send it.
    a, b = ((d / s / "truth.csv").read_text().splitlines() for s in ("full", "plain"))
    n = min(len(a), len(b))
    assert n > CYCLES and a[:n] == b[:n]
    # And safe, from the plant's truth: both drives reached OPERATION ENABLED, none faulted.
    lines = (d / "full" / "truth.csv").read_text().splitlines()
    header = lines[0].split(",")
    for axis in ("x", "y"):
        i = header.index(f"{axis}.statusword")
        sw = [int(float(r.split(",")[i])) for r in lines[1:]]
        assert any(s & 0x6F == 0x27 for s in sw), axis
        assert not any(s & 0x4F in (0x08, 0x0F) for s in sw), axis
