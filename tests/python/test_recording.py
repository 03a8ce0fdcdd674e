"""`--record` (issue 27): the records both processes write, read back with the field's own
readers (asammdf for MF4, the `mcap` package for MCAP, python-can for candump -L and ASC) and
compared value by value with the CSV capture / truth of the same run."""

import csv
import json
import math
import pathlib
import signal
import time
import urllib.request

import can
import numpy as np
import pytest
from asammdf import MDF
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from conftest import Child, _ports

GROUP = "239.74.163.2"
CYCLES = 600


def read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    cols = {h: np.array([float(r[i]) for r in body]) for i, h in enumerate(header)}
    return header, cols


def flatten(obj, prefix=""):
    out = {}
    for k, v in obj.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = math.nan if v is None else float(v)
    return out


@pytest.fixture(scope="module")
def run(plant_bin, target_bin, private_netns, tmp_path_factory):
    """One lockstep run, both processes recording every format beside their CSV."""
    d = tmp_path_factory.mktemp("recording")
    bus = f"udp://{GROUP}:{next(_ports)}"
    plant = Child(
        [plant_bin, "--bus", bus, "--mode", "lockstep", "--idle-exit-s", "5", "--rt-priority", "0",
         "--truth", d / "truth.csv", "--record", d / "plant.mcap", "--record", d / "plant.mf4"],
        d, "plant")
    try:
        plant.wait_output("plant-emulator: 2 axes on", timeout=20)
        target = Child(
            [target_bin, "--bus", bus, "--mode", "lockstep", "--cycles", str(CYCLES), "--rt-priority", "0",
             "--capture", d / "capture.csv", "--report", d / "report.json",
             "--record", d / "target.mcap", "--record", d / "target.mf4",
             "--record", d / "target.log", "--record", d / "target.asc"],
            d, "target")
        assert target.wait(60) == 0, target.stdout() + target.stderr()
        assert plant.signal(signal.SIGTERM, timeout=20) == 0, plant.stderr()
    finally:
        plant.kill()
    report = json.loads((d / "report.json").read_text())
    return d, report, plant


def test_report_counts_the_record_and_nothing_was_dropped(run):
    d, report, plant = run
    rec = report["record"]
    assert [pathlib.Path(f["path"]).name for f in rec["files"]] == [
        "target.mcap", "target.mf4", "target.log", "target.asc"]
    assert rec["dropped_rows"] == 0 and rec["dropped_frames"] == 0
    assert all(f["error"] is None for f in rec["files"])
    # Every cycle's row is in the signal records; the frame logs hold the same frame count.
    assert rec["files"][0]["rows"] == report["capture"]["rows"] > CYCLES
    frames = {f["frames"] for f in rec["files"]}
    assert len(frames) == 1 and frames.pop() > 3 * CYCLES
    assert "record dropped 0 rows, 0 frames" in plant.stderr()


@pytest.mark.parametrize("name,csv_name", [("target", "capture.csv"), ("plant", "truth.csv")])
def test_asammdf_reads_the_mf4_signals_equal_to_the_csv(run, name, csv_name):
    d, _, _ = run
    header, cols = read_csv(d / csv_name)
    with MDF(d / f"{name}.mf4") as mdf:
        for h in header:
            sig = mdf.get(h)
            assert np.array_equal(sig.samples, cols[h], equal_nan=True), h
            # The master channel is the capture's time.
            assert np.array_equal(sig.timestamps, cols["t_s"]), h
        assert mdf.get("t_s").unit == "s"
        assert mdf.get("x.theta").unit == "rad"
        assert mdf.get("x.current_a").unit == "A"


def candump(d, name):
    with can.LogReader(d / name) as r:
        return list(r)


def test_asammdf_reads_the_can_bus_logging_equal_to_the_frame_log(run):
    d, _, _ = run
    log = candump(d, "target.log")
    with MDF(d / "target.mf4") as mdf:
        ids = mdf.get("CAN_DataFrame.ID").samples
        lens = mdf.get("CAN_DataFrame.DataLength").samples
        data = mdf.get("CAN_DataFrame.DataBytes").samples
        dirs = mdf.get("CAN_DataFrame.Dir").samples
        ide = mdf.get("CAN_DataFrame.IDE").samples
    assert len(ids) == len(log)
    for k, m in enumerate(log):
        assert ids[k] == m.arbitration_id and bool(ide[k]) == m.is_extended_id
        assert bytes(data[k][: lens[k]]) == bytes(m.data), k
        assert dirs[k] == (0 if m.is_rx else 1)
    # Both directions of a master: SYNC (0x080) sent, the drives' TPDO1 (0x181) received.
    tx = {m.arbitration_id for m in log if not m.is_rx}
    rx = {m.arbitration_id for m in log if m.is_rx}
    assert 0x080 in tx and 0x181 in rx


def test_python_can_reads_asc_and_candump_alike(run):
    d, _, _ = run
    log, asc = candump(d, "target.log"), candump(d, "target.asc")
    assert len(log) == len(asc) > 3 * CYCLES
    for a, b in zip(log, asc):
        assert (a.arbitration_id, bytes(a.data), a.is_rx, a.is_extended_id) == (
            b.arbitration_id, bytes(b.data), b.is_rx, b.is_extended_id)
    # ASC times are relative to the measurement's start; the candump log's absolute.
    assert abs((asc[-1].timestamp - asc[0].timestamp) - (log[-1].timestamp - log[0].timestamp)) < 1e-5


def test_python_can_converts_the_candump_log_to_a_blf_that_reads_back_equal(run):
    # No BLF writer of our own (docs/recording.md: no well-kept Rust one): python-can's
    # logconvert makes the BLF that CANoe / CANalyzer open, from the candump log.
    import subprocess
    import sys
    d, _, _ = run
    subprocess.run([sys.executable, "-m", "can.logconvert", str(d / "target.log"), str(d / "target.blf")],
                   check=True, capture_output=True, timeout=120)
    log = candump(d, "target.log")
    with can.BLFReader(d / "target.blf") as r:
        blf = list(r)
    assert len(blf) == len(log) > 3 * CYCLES
    for a, b in zip(log, blf):
        assert (a.arbitration_id, bytes(a.data), a.is_rx, a.is_extended_id, a.is_fd) == (
            b.arbitration_id, bytes(b.data), b.is_rx, b.is_extended_id, b.is_fd)
        # BLF stores times in ns since its start (SYSTEMTIME, ms) : equal to well under a ms.
        assert abs(a.timestamp - b.timestamp) < 1e-3


@pytest.mark.parametrize("name,csv_name", [("target", "capture.csv"), ("plant", "truth.csv")])
def test_mcap_reader_reads_every_channel_equal_to_the_csv(run, name, csv_name):
    d, _, _ = run
    header, cols = read_csv(d / csv_name)
    with open(d / f"{name}.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert topics == {f"/{name}/signals", f"/{name}/can", f"/{name}/events"}
        assert summary.chunk_indexes, "chunked and indexed"
        by_topic = {t: [] for t in topics}
        for schema, channel, message in reader.iter_messages():
            by_topic[channel.topic].append((schema.name, message, json.loads(message.data)))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    rows = by_topic[f"/{name}/signals"]
    assert len(rows) == len(cols["t_s"])
    for k, (schema, _, obj) in enumerate(rows):
        flat = flatten(obj)
        assert schema == "rig.Signals"
        assert list(flat) == header
        for h in header:
            v, c = flat[h], cols[h][k]
            assert v == c or (math.isnan(v) and math.isnan(c)), (h, k)
    frames = by_topic[f"/{name}/can"]
    assert len(frames) > 3 * CYCLES
    # 11-bit frames, and the plant's lockstep end-of-answer marker (29-bit 0x1F000080,
    # docs/canopen.md) as the only extended one.
    marker = [f for f in frames if f[2]["extended"]]
    assert all(f[2]["id"] == 0x1F000080 and f[2]["len"] <= 1 for f in marker)
    assert len(marker) >= CYCLES, "one marker per SYNC"
    assert all(0 <= f[2]["id"] < 0x800 for f in frames if not f[2]["extended"])
    assert all(len(f[2]["data"]) == f[2]["len"] for f in frames)
    events = [e[2] for e in by_topic[f"/{name}/events"]]
    assert all(e["name"] == name for e in events)
    states = [e["message"] for e in events if e["kind"] == "drive_state"]
    assert any("OPERATION ENABLED" in s for s in states), states
    assert any(e["kind"] == "nmt" for e in events)
    assert meta["run"]["mode"] == "lockstep"
    assert meta["recording"]["dropped_rows"] == "0"
    assert meta["recording"]["rows"] == str(len(rows))
    if name == "target":
        # The master's frames equal its candump log, frame by frame.
        log = candump(d, "target.log")
        assert [(f[2]["id"], bytes(f[2]["data"]), f[2]["dir"] == "rx") for f in frames] == [
            (m.arbitration_id, bytes(m.data), m.is_rx) for m in log]
    else:
        assert meta["run"]["seed"] == "1"


@pytest.fixture(scope="module")
def killed(plant_bin, target_bin, private_netns, tmp_path_factory):
    """A recording plant SIGKILLed in the middle of a lockstep run."""
    d = tmp_path_factory.mktemp("killed")
    bus = f"udp://{GROUP}:{next(_ports)}"
    plant = Child([plant_bin, "--bus", bus, "--mode", "lockstep", "--idle-exit-s", "5", "--rt-priority", "0",
                   "--truth", d / "truth.csv", "--record", d / "plant.mcap", "--record", d / "plant.mf4"],
                  d, "plant")
    target = None
    try:
        plant.wait_output("plant-emulator: 2 axes on", timeout=20)
        target = Child([target_bin, "--bus", bus, "--mode", "lockstep", "--cycles", "100000000",
                        "--rt-priority", "0"], d, "target")
        # The recorder flushes every file at least every second: after 3.5 s some flushes are
        # in. The truth CSV is flushed when its buffer fills: wait for some of its rows too (a
        # loaded host runs the lockstep slowly).
        start = time.monotonic()
        while time.monotonic() - start < 3.5 or (d / "truth.csv").read_bytes().count(b"\n") < 300:
            assert time.monotonic() - start < 120, "no truth rows on disk"
            assert plant.alive() and target.alive(), plant.stderr() + target.stderr()
            time.sleep(0.1)
        plant.proc.kill()
        plant.proc.wait(timeout=10)
    finally:
        plant.kill()
        if target:
            target.kill()
    return d


def complete_csv_rows(path):
    """The rows of a CSV cut by a kill: the last line only if it is complete."""
    text = path.read_text()
    lines = text.split("\n")
    header = lines[0].split(",")
    rows = []
    for line in lines[1:-1]:  # after the last newline: a partial line or nothing
        fields = line.split(",")
        assert len(fields) == len(header), line
        rows.append([float(x) for x in fields])
    return header, np.array(rows).reshape(-1, len(header))


def test_a_sigkilled_run_leaves_an_mcap_readable_up_to_its_last_chunk(killed):
    data = (killed / "plant.mcap").read_bytes()
    assert len(data) > 0
    rows = []
    ended_cleanly = True
    with open(killed / "plant.mcap", "rb") as f:
        try:
            topics = {}
            for rec in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                kind = type(rec).__name__
                if kind == "Channel":
                    topics[rec.id] = rec.topic
                elif kind == "Message" and topics.get(rec.channel_id) == "/plant/signals":
                    rows.append(json.loads(rec.data)["sync"])
        except Exception:  # the truncated tail: the last, incomplete chunk
            ended_cleanly = False
    assert not ended_cleanly or data[-8:] != b"\x89MCAP0\r\n", "a killed run has no footer"
    assert len(rows) > 100, len(rows)
    # Everything before the cut: consecutive SYNC indices from the first row on.
    assert rows == list(range(rows[0], rows[0] + len(rows)))


def test_a_sigkilled_run_leaves_an_mf4_that_asammdf_reads_up_to_its_last_flush(killed):
    header, cols = complete_csv_rows(killed / "truth.csv")
    with MDF(killed / "plant.mf4") as mdf:
        t = mdf.get("t_s")
        n_mf4 = len(t.samples)
        # Unflushed records are not linked: the file ends at a flush (at most ~1 s behind).
        assert n_mf4 > 100, n_mf4
        n = min(n_mf4, len(cols))
        assert n > 100, (n_mf4, len(cols))
        for i, h in enumerate(header):
            sig = mdf.get(h)
            assert len(sig.samples) == n_mf4, h
            assert np.array_equal(sig.samples[:n], cols[:n, i], equal_nan=True), h
            assert np.array_equal(sig.timestamps[:n], cols[:n, header.index("t_s")]), h
        assert mdf.get("x.theta").unit == "rad"
        # The bus logging up to its last flush too: the drives' TPDO1 received, SYNCs seen.
        ids = mdf.get("CAN_DataFrame.ID").samples
        assert len(ids) > 300 and 0x080 in set(ids.tolist()) and 0x181 in set(ids.tolist())
    # The truth's SYNC column counts up without a gap in the MF4 as in the CSV.
    sync = cols[:n, header.index("sync")]
    assert np.array_equal(sync, np.arange(sync[0], sync[0] + n))


def is_tpdo(m):
    # CiA 301 TPDO1..4 of nodes 1..127: 0x180 + n, 0x280 + n, 0x380 + n, 0x480 + n.
    return not m.is_extended_id and 0x181 <= m.arbitration_id <= 0x4FF and (m.arbitration_id & 0x7F) != 0 \
        and (m.arbitration_id >> 7) in (3, 5, 7, 9)


def test_can_player_replays_the_recorded_master_into_a_fresh_plant_with_identical_tpdos(run, plant_bin, tmp_path):
    """The master's half of the candump log (read with can.LogReader, as can.Player does) is
    sent with python-can into a fresh lockstep plant on a private bus, frame by frame: after
    each master frame the replay waits until the plant has answered as often as it had in the
    recording by then (a lockstep plant answers each SYNC with its TPDOs). The plant's TPDOs of
    the replay must equal the recorded ones, frame by frame."""
    d, _, _ = run
    log = candump(d, "target.log")
    master_ids = {m.arbitration_id for m in log if not m.is_rx}
    plant_ids = {m.arbitration_id for m in log if m.is_rx}
    # Own frames come back over multicast loop: tell them apart by id (CANopen ids have one sender).
    assert not master_ids & plant_ids, master_ids & plant_ids
    steps = []  # (master frame, plant frames recorded after it by the next master frame)
    for m in log:
        if not m.is_rx:
            steps.append((m, 0))
        elif steps:
            steps[-1] = (steps[-1][0], steps[-1][1] + 1)
    recorded = [(m.arbitration_id, bytes(m.data)) for m in log if m.is_rx and is_tpdo(m)]
    syncs = sum(1 for m, _ in steps if m.arbitration_id == 0x080)
    assert syncs > CYCLES and len(recorded) > 2 * CYCLES

    port = next(_ports)
    plant = Child([plant_bin, "--bus", f"udp://{GROUP}:{port}", "--mode", "lockstep", "--idle-exit-s", "5",
                   "--rt-priority", "0"], tmp_path, "plant")
    replayed = []
    heard = 0
    try:
        with can.Bus(interface="udp_multicast", channel=GROUP, port=port) as bus:
            plant.wait_output("plant-emulator: 2 axes on", timeout=20)

            def take(msg):
                nonlocal heard
                if msg.arbitration_id in master_ids:
                    return  # our own frame, looped back
                heard += 1
                if is_tpdo(msg):
                    replayed.append((msg.arbitration_id, bytes(msg.data)))

            # Frames the plant sent before it heard anything (its boot-up) are not part of the replay.
            while (msg := bus.recv(timeout=0.2)) is not None:
                if msg.arbitration_id in master_ids:
                    continue
            expected = 0
            for m, answers in steps:
                bus.send(can.Message(arbitration_id=m.arbitration_id, data=m.data,
                                     is_extended_id=m.is_extended_id, is_remote_frame=m.is_remote_frame,
                                     dlc=m.dlc))
                expected += answers
                # Lockstep pace: the next frame only once the plant has answered this one (noisy
                # host: a generous bound, it is a hang detector, not a timing check).
                deadline = time.monotonic() + 10
                while heard < expected and time.monotonic() < deadline:
                    msg = bus.recv(timeout=0.5)
                    if msg is not None:
                        take(msg)
                assert heard >= expected, (f"plant answered {heard} of {expected} frames by master frame "
                                           f"{m}", plant.stderr())
            # Anything still in flight.
            while (msg := bus.recv(timeout=0.3)) is not None:
                take(msg)
    finally:
        plant.kill()
    assert len(replayed) == len(recorded), (len(replayed), len(recorded))
    for k, (a, b) in enumerate(zip(replayed, recorded)):
        assert a == b, (k, a, b)


def http(method, url, body=None):
    req = urllib.request.Request(url, method=method, data=None if body is None else json.dumps(body).encode(),
                                 headers={"Content-Type": "application/json"} if body is not None else {})
    with urllib.request.urlopen(req, timeout=20) as r:
        return r.status, r.headers, r.read()


@pytest.mark.parametrize("process", ["target", "plant"])
def test_http_captures_download_as_mcap_and_mf4_equal_to_the_csv(plant_bin, target_bin, private_netns, tmp_path,
                                                                  process):
    """GET /captures/{id}.mcap and .mf4 from a running process: asammdf and the mcap reader
    read them, every channel equal to the same capture's CSV download."""
    bus = f"udp://{GROUP}:{next(_ports)}"
    port = {"target": next(_ports), "plant": next(_ports)}
    plant = Child([plant_bin, "--bus", bus, "--mode", "lockstep", "--idle-exit-s", "5", "--rt-priority", "0",
                   "--http", f"127.0.0.1:{port['plant']}"], tmp_path, "plant")
    target = None
    try:
        plant.wait_output("plant-emulator: 2 axes on", timeout=20)
        target = Child([target_bin, "--bus", bus, "--mode", "lockstep", "--cycles", "100000000",
                        "--rt-priority", "0", "--http", f"127.0.0.1:{port['target']}"], tmp_path, "target")
        base = f"http://127.0.0.1:{port[process]}"
        deadline = time.monotonic() + 30
        while True:
            try:
                _, _, body = http("GET", base + "/signals")
                break
            except OSError:
                assert time.monotonic() < deadline and target.alive(), target.stderr() + plant.stderr()
                time.sleep(0.1)
        names = [s["name"] for s in json.loads(body)]
        units = {s["name"]: s["unit"] for s in json.loads(body)}
        # More rows than one download chunk (2048): the streams come in many pieces.
        length = 5000
        _, _, body = http("POST", base + "/captures", {"signals": names, "length": length})
        cid = json.loads(body)["id"]
        while json.loads(http("GET", f"{base}/captures/{cid}")[2])["state"] != "done":
            assert time.monotonic() < deadline + 60 and target.alive(), target.stderr()
            time.sleep(0.1)
        files = {}
        for ext, ctype in [("csv", "text/csv; charset=utf-8"), ("mcap", "application/vnd.mcap"),
                           ("mf4", "application/octet-stream")]:
            status, headers, data = http("GET", f"{base}/captures/{cid}.{ext}")
            assert status == 200 and headers["Content-Type"] == ctype, (ext, headers)
            assert f'filename="capture-{cid}.{ext}"' in headers["Content-Disposition"]
            files[ext] = tmp_path / f"capture.{ext}"
            files[ext].write_bytes(data)
    finally:
        if target:
            target.kill()
        plant.kill()
    lines = [l for l in files["csv"].read_text().splitlines() if not l.startswith("#")]
    header = lines[0].split(",")
    assert header == ["cycle", "time_s"] + names
    csv_rows = np.array([[float(x) for x in l.split(",")] for l in lines[1:]])
    assert csv_rows.shape == (length, len(header))
    col = {h: csv_rows[:, i] for i, h in enumerate(header)}

    with MDF(files["mf4"]) as mdf:
        for h in header:
            sig = mdf.get(h)
            assert np.array_equal(sig.samples, col[h], equal_nan=True), h
            assert np.array_equal(sig.timestamps, col["time_s"]), h
            if units.get(h):
                assert sig.unit == units[h], h
        assert mdf.get("time_s").unit == "s"

    with open(files["mcap"], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert {c.topic for c in summary.channels.values()} == {"/capture/signals"}
        assert summary.chunk_indexes, "chunked and indexed"
        msgs = [json.loads(m.data) for _, _, m in reader.iter_messages()]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert len(msgs) == length
    assert meta["run"]["capture"] == str(cid)
    for k, obj in enumerate(msgs):
        flat = flatten(obj)
        assert list(flat) == header
        for h in header:
            v, c = flat[h], col[h][k]
            assert v == c or (math.isnan(v) and math.isnan(c)), (h, k)
