"""The MCAP of each `target-rt test` run (issue 27, item 2): `capture.mcap` beside capture.csv
and truth.csv, read with the `mcap` package and compared value by value with both CSVs, every
channel read; the same lockstep run twice gives the same bytes."""

import csv
import json
import math
import subprocess
import sys

import pytest
from mcap.reader import make_reader

from conftest import REPO

try:
    import rig_bench
except ImportError:  # not pip-installed: the checkout's copy
    sys.path.insert(0, str(REPO / "python"))
    import rig_bench

SUITE = REPO / "examples" / "bench-tests"
# A parameter schedule, a plant PATCH at a held cycle, a reference change; an injected drive
# fault (EMCY, FAULT state, the plant's fault bits).
RUNS = [("params.toml", "*_mid_run"), ("faults.toml", "drive_fault")]
TESTS = ["params/reference_change_mid_run", "params/gain_change_mid_run",
         "params/load_change_mid_run", "faults/drive_fault"]
TOPICS = {"/target/signals", "/target/events", "/plant/signals", "/plant/events", "/run/events"}


def _bench(args, cwd):
    target = rig_bench.find_binary("target-rt")
    plant = rig_bench.find_binary("plant-emulator")
    return subprocess.run([str(target), "test", *args, "--plant-bin", str(plant)],
                          capture_output=True, text=True, cwd=cwd, timeout=600)


@pytest.fixture(scope="module")
def reports(private_netns, tmp_path_factory):
    """Two report dirs of the same tests, same seeds and files."""
    d = tmp_path_factory.mktemp("record-bench")
    for side in ("a", "b"):
        for toml, pattern in RUNS:
            r = _bench([str(SUITE / toml), "--filter", pattern, "--jobs", "2", "--report-dir", side], d)
            assert r.returncode == 0, r.stdout + r.stderr
            # No MCAP write error was reported.
            assert "capture.mcap" not in r.stderr, r.stderr
    return d / "a", d / "b"


def read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], [[float(c) for c in r] for r in rows[1:]]


def flatten(obj, prefix=""):
    out = {}
    for k, v in obj.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = math.nan if v is None else float(v)
    return out


def read_mcap(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        by_topic = {t: [] for t in channels}
        for schema, channel, message in reader.iter_messages():
            by_topic[channel.topic].append((schema.name, message, json.loads(message.data)))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    return summary, channels, by_topic, meta


@pytest.mark.parametrize("test", TESTS)
def test_the_run_mcap_equals_the_capture_and_truth_csv_sample_by_sample(reports, test):
    d = reports[0] / test
    summary, channels, by_topic, meta = read_mcap(d / "capture.mcap")
    assert set(channels) == TOPICS
    assert summary.chunk_indexes, "chunked and indexed"
    for topic, csv_name in (("/target/signals", "capture.csv"), ("/plant/signals", "truth.csv")):
        header, rows = read_csv(d / csv_name)
        msgs = by_topic[topic]
        assert len(msgs) == len(rows) > 1000, (topic, len(msgs), len(rows))
        t_col = header.index("t_s")
        for k, ((schema, message, obj), row) in enumerate(zip(msgs, rows)):
            assert schema == "rig.Signals"
            flat = flatten(obj)
            assert list(flat) == header, (topic, k)
            for h, c in zip(header, row):
                v = flat[h]
                assert v == c or (math.isnan(v) and math.isnan(c)), (topic, k, h, v, c)
            # Log time is the record's t_s (no wall clock in the file).
            assert message.log_time == round(row[t_col] * 1e9), (topic, k)
        assert channels[topic].metadata["unit.x.theta"] == "rad"
        assert channels[topic].metadata["unit.t_s"] == "s"
    # The drives' states, read from the statusword columns of both records.
    for src in ("target", "plant"):
        ev = [e[2] for e in by_topic[f"/{src}/events"]]
        assert all(e["name"] == src for e in ev)
        assert any(e["kind"] == "drive_state" and "OPERATION ENABLED" in e["message"] for e in ev), ev[:5]
    # The run's own events are result.json's, in time order.
    result = json.loads((d / "result.json").read_text())
    want = sorted(((round(e["t_s"] * 1e9), f'{e["name"]}: {e["detail"]}') for e in result["events"]),
                  key=lambda x: x[0])
    got = [(m.log_time, obj["message"]) for _, m, obj in by_topic["/run/events"]]
    assert sorted(got) == sorted(want) and [t for t, _ in got] == sorted(t for t, _ in got)
    assert any(m.startswith("start: ") for _, m in got)
    # The run metadata is the result's setup (command lines with the private bus masked).
    run = meta["run"]
    assert run["test"] == test.split("/")[1] and run["process"] == "target-rt test"
    for k, v in result["setup"]:
        assert run[k] == v, k
    assert run["mode"] == "lockstep" and run["seed"] == "1"


def test_drive_fault_and_parameter_changes_are_events(reports):
    a = reports[0]
    _, _, by_topic, _ = read_mcap(a / "faults/drive_fault/capture.mcap")
    plant = [e[2] for e in by_topic["/plant/events"]]
    assert any(e["kind"] == "fault" for e in plant), plant
    target = [e[2] for e in by_topic["/target/events"]]
    faults = [e for e in target if e["kind"] == "drive_state" and "FAULT" in e["message"]]
    assert faults and all(e["level"] >= 3 for e in faults), target
    assert any(e["kind"] == "running" and e["message"] == "stopped running" for e in target), target
    # A scheduled parameter change (--param-schedule keeps params_version: no /target/events
    # entry) is on /run/events at its cycle.
    _, _, by_topic, _ = read_mcap(a / "params/gain_change_mid_run/capture.mcap")
    sets = [(m.log_time, o["message"]) for _, m, o in by_topic["/run/events"] if "kp_pos" in o["message"]]
    assert (3_000_000_000, 'step 1: set {"kp_pos":2}') in sets, sets


def test_the_same_lockstep_run_gives_the_same_mcap_bytes(reports):
    a, b = reports
    for test in TESTS:
        for f in ("capture.csv", "truth.csv", "capture.mcap"):
            assert (a / test / f).read_bytes() == (b / test / f).read_bytes(), (test, f)
