#!/usr/bin/env bash
# Benchmark (not a timed test): what --record costs the cycle (issue 27, item 5). target-rt +
# plant-emulator in realtime at 1 kHz, ROUNDS rounds of DURATION_S each, every round a run
# without and a run with recording every signal and frame of both processes (--record x.mcap
# --record x.mf4 --record x.log on both, target-rt also x.asc), interleaved (the order
# alternates) so that a neighbour's noise falls on both sides alike. Prints per run target-rt's
# exec-time p50 / p99 / max, missed feedback, overruns, the plant's SYNC handling p99, the
# on-CPU time per cycle of target-rt's cycle thread and of both capture writers (schedstat),
# and the record's drops; then per round and as medians the two sides side by side with the
# ratio. Exec time runs from the wake to the cycle's end, the wait for the plant's answer
# included: where more than 1 % of cycles wait to the end of the feedback window (0.8 period),
# p99 is that window's end (~800 us at 1 kHz) whatever else happens; hence also p99.9 and the
# share of cycles whose feedback came in time.
#
#   tests/bench/recording.sh [DURATION_S=10] [ROUNDS=5]
# Env: PLANT_BIN / TARGET_BIN (else the release build is built), PRIO (SCHED_FIFO of the cycle,
#   80; the plant PRIO-10; 0: none), PORT (UDP port, 45990), OUT (folder, a temp dir).
# As root it runs itself in a private network namespace (loopback only: the bus and both HTTP
# ports cannot meet other runs on the machine).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
if [ "$(id -u)" = 0 ] && [ -z "${REC_BENCH_NETNS:-}" ]; then
    exec env REC_BENCH_NETNS=1 unshare -n sh -c \
        'ip link set lo up && ip route add 239.0.0.0/8 dev lo && exec bash "$0" "$@"' "$0" "$@"
fi
duration=${1:-10}
rounds=${2:-5}
prio=${PRIO:-80}
port=${PORT:-45990}
out=${OUT:-$(mktemp -d /tmp/rec-bench.XXXXXX)}
mkdir -p "$out"
if [ -z "${PLANT_BIN:-}" ] || [ -z "${TARGET_BIN:-}" ]; then
    (cd "$root" && cargo build -q --release -p plant-emulator -p target-rt)
    dir="${CARGO_TARGET_DIR:-$root/target}/release"
    PLANT_BIN="$dir/plant-emulator"
    TARGET_BIN="$dir/target-rt"
fi
bus="udp://239.74.163.2:$port"
cycles=$(( duration * 1000 ))
pprio=$(( prio > 10 ? prio - 10 : 0 ))

cpu_sample() { # role=pid ... -> "role tid comm ns" lines, the sampling time first (one process:
    # forks are slow on a loaded host)
    python3 - "$@" <<'PY'
import glob, sys, time
print("t", time.time())
for a in sys.argv[1:]:
    role, pid = a.split("=")
    for t in glob.glob(f"/proc/{pid}/task/*"):
        try:
            comm = open(f"{t}/comm").read().strip()
            ns = open(f"{t}/schedstat").read().split()[0]
        except OSError:
            continue
        print(role, t.rsplit("/", 1)[1], comm, ns)
PY
}

one() { # $1 = side (plain|record), $2 = round
    local d="$out/$1-$2"; mkdir -p "$d"
    local prec=() trec=()
    if [ "$1" = record ]; then
        prec=(--record "$d/plant.mcap" --record "$d/plant.mf4" --record "$d/plant.log")
        trec=(--record "$d/target.mcap" --record "$d/target.mf4" --record "$d/target.log" --record "$d/target.asc")
    fi
    "$PLANT_BIN" --bus "$bus" --mode realtime --idle-exit-s 5 --rt-priority "$pprio" \
        --http 127.0.0.1:8702 --truth "$d/truth.csv" "${prec[@]}" >"$d/plant.out" 2>&1 &
    local pp=$!
    sleep 0.5
    "$TARGET_BIN" --bus "$bus" --mode realtime --cycles "$cycles" --rt-priority "$prio" --http off \
        --capture "$d/capture.csv" --report "$d/report.json" "${trec[@]}" >"$d/target.out" 2>&1 &
    local tp=$!
    # On-CPU time (ns, schedstat) of each thread of both processes, 1 s in and 2 s before the
    # end: the cycle threads' own work per cycle, and what the writers take.
    sleep 1; cpu_sample target="$tp" plant="$pp" >"$d/cpu-a.txt"
    sleep $(( duration > 4 ? duration - 3 : 1 )); cpu_sample target="$tp" plant="$pp" >"$d/cpu-b.txt"
    wait "$tp" || true
    # The plant's SYNC handling time, while it still runs (its idle exit is 5 s away).
    python3 -c 'import sys, urllib.request; sys.stdout.write(urllib.request.urlopen("http://127.0.0.1:8702/status", timeout=2).read().decode())' \
        >"$d/plant-status.json" 2>/dev/null || echo '{}' >"$d/plant-status.json"
    kill -TERM "$pp" 2>/dev/null || true
    wait "$pp" 2>/dev/null || true
    python3 - "$d" "$1" "$2" <<'PY'
import json, re, sys
d, side, rnd = sys.argv[1:4]
r = json.load(open(f"{d}/report.json"))
e = r["exec_us"]
rec = r.get("record") or {}
try:
    pe = json.load(open(f"{d}/plant-status.json"))["sync_exec_us"]["p99"]
except Exception:
    pe = float("nan")
pl = open(f"{d}/plant.out").read()
m = re.search(r"record dropped (\d+) rows, (\d+) frames", pl)
pdrops = f"{m.group(1)}/{m.group(2)}" if m else "-"
errs = [f["error"] for f in rec.get("files", []) if f.get("error")]
def sample(name):
    t, ns = 0.0, {}
    for line in open(f"{d}/{name}"):
        f = line.split()
        if f[0] == "t":
            t = float(f[1])
        elif len(f) == 4:
            ns[(f[0], f[1])] = (f[2], int(f[3]))
    return t, ns
(ta, a), (tb, b) = sample("cpu-a.txt"), sample("cpu-b.txt")
us_per_s = {}  # thread name -> on-CPU us per s of wall time (= per cycle at 1 kHz / 1000)
for k, (comm, ns) in b.items():
    if k in a:
        key = f"{k[0]}.{comm}"
        us_per_s[key] = us_per_s.get(key, 0.0) + (ns - a[k][1]) / 1e3 / (tb - ta)
cyc = us_per_s.get("target.cycle", float("nan")) / 1000
pw = us_per_s.get("plant.capture-writer", 0) / 1000
tw = us_per_s.get("target.capture-writer", 0) / 1000
share = r["timing"]["feedback_on_time_share"]
print(f'{side:<6} {rnd:>2} exec_us p50 {e["p50"]:7.1f} p99 {e["p99"]:7.1f} p999 {e["p999"]:7.1f} max {e["max"]:8.1f}  '
      f'missed_feedback {r["missed_feedback"]:4d} on_time {share:.4f} overruns {r["overruns"]:3d}  plant_sync_p99 {pe:7.1f}  '
      f'cycle_cpu_us {cyc:6.1f} writer_cpu_us {tw:6.1f}/{pw:6.1f}  '
      f'drops target {rec.get("dropped_rows", "-")}/{rec.get("dropped_frames", "-")} plant {pdrops}'
      + (f"  ERRORS {errs}" if errs else ""))
PY
}

echo "recording cost: $rounds rounds x ${duration}s, realtime 1 kHz, prio $prio, $(basename "$TARGET_BIN") at $TARGET_BIN"
echo "load before: $(cut -d' ' -f1-3 /proc/loadavg), $(nproc) CPUs"
for r in $(seq 1 "$rounds"); do
    if [ $(( r % 2 )) = 1 ]; then one plain "$r"; one record "$r"; else one record "$r"; one plain "$r"; fi
done | tee "$out/runs.txt"
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"
python3 - "$out/runs.txt" <<'PY'
import re, statistics, sys
runs = {}
for line in open(sys.argv[1]):
    f = line.split()
    get = lambda k: float(re.search(k + r" +([\d.na]+)", line).group(1))
    runs[(f[0], int(f[1]))] = (get("p99"), int(get("missed_feedback")), get("plant_sync_p99"),
                               get("cycle_cpu_us"), get("p50"), get("on_time"))
rounds = sorted({r for _, r in runs})
print("round  exec p99 plain / record (us)  ratio   missed feedback plain / record   plant SYNC p99 plain / record")
for r in rounds:
    a, b = runs.get(("plain", r)), runs.get(("record", r))
    if a and b:
        print(f"{r:>5}  {a[0]:9.1f} / {b[0]:9.1f}      {b[0] / a[0]:5.3f}   {a[1]:6d} / {b[1]:6d}"
              f"                  {a[2]:7.1f} / {b[2]:7.1f}")
med = lambda side, i: statistics.median(v[i] for (s, _), v in runs.items() if s == side)
p, q = med("plain", 0), med("record", 0)
print(f"median exec p99: plain {p:.1f} us, record {q:.1f} us, ratio {q / p:.3f} ({(q / p - 1) * 100:+.1f} %)")
print(f"median missed feedback: plain {med('plain', 1)}, record {med('record', 1)}")
print(f"median plant SYNC p99: plain {med('plain', 2):.1f} us, record {med('record', 2):.1f} us")
print(f"median exec p50: plain {med('plain', 4):.1f} us, record {med('record', 4):.1f} us")
print(f"median share of cycles with their feedback in time: plain {med('plain', 5):.4f}, record {med('record', 5):.4f}")
c, e = med("plain", 3), med("record", 3)
print(f"median target cycle thread on-CPU per cycle: plain {c:.1f} us, record {e:.1f} us, ratio {e / c:.3f}")
PY
echo "runs in $out"
