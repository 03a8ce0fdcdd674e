#!/usr/bin/env bash
# Benchmark (not a timed test): what --record costs the cycle (issue 27, item 5). target-rt +
# plant-emulator in realtime at 1 kHz, ROUNDS rounds of DURATION_S each, every round a run
# without and a run with recording every signal and frame of both processes (--record x.mcap
# --record x.mf4 --record x.log on both, target-rt also x.asc), interleaved (the order
# alternates) so that a neighbour's noise falls on both sides alike.
#
# Two cycle times per run, from target-rt's report:
# - exec_us: wake to the pass's end, the feedback wait included. Where more than 1 % of cycles
#   wait to the end of the feedback window (0.8 period), its p99 is that window's end (~800 us)
#   whatever the cycle does: bimodal from run to run, it cannot judge a 5 % cost.
# - compute_us: the same pass less the time blocked in the feedback wait (begin, frame
#   handling and sends, end, the application step, the capture / record pushes): the cycle's
#   own work, what recording can add to. Its p99 / p99.9 / mean judge the criterion.
# Per run also missed feedback, overruns, the plant's SYNC handling p99, the on-CPU time per
# cycle of target-rt's cycle thread and of both capture writers (schedstat), the record's
# drops. Then per round record / plain ratios, and over the rounds: the median ratio, its
# spread (quartiles, range) and a 95 % bootstrap interval (rounds resampled, fixed seed);
# missed feedback as the ratio of the totals with its bootstrap interval and the rounds where
# recording missed more. The verdict is "met" only when the interval's upper end is <= 1.05.
#
#   tests/bench/recording.sh [DURATION_S=10] [ROUNDS=10]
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
rounds=${2:-10}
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
c = r.get("compute_us") or {"p50": float("nan"), "p99": float("nan"), "p999": float("nan"), "mean": float("nan")}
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
      f'compute_us p50 {c["p50"]:6.1f} p99 {c["p99"]:6.1f} p999 {c["p999"]:6.1f} mean {c["mean"]:6.2f}  '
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
import random, re, statistics, sys
runs = {}
for line in open(sys.argv[1]):
    f = line.split()
    if len(f) < 2 or f[0] not in ("plain", "record"):
        continue
    def group(name):  # "name p50 X p99 Y p999 Z ..." -> {"p50": X, ...}
        k = f.index(name) + 1
        out = {}
        while k + 1 < len(f) and re.fullmatch(r"-?[\d.]+|nan", f[k + 1]):
            out[f[k]] = float(f[k + 1])
            k += 2
        return out
    num = lambda key: float(f[f.index(key) + 1])
    e, c = group("exec_us"), group("compute_us")
    runs[(f[0], int(f[1]))] = {
        "exec p50": e["p50"], "exec p99": e["p99"], "exec p99.9": e["p999"],
        "compute p50": c["p50"], "compute p99": c["p99"], "compute p99.9": c["p999"],
        "compute mean": c["mean"], "missed": num("missed_feedback"), "on_time": num("on_time"),
        "overruns": num("overruns"), "plant sync p99": num("plant_sync_p99"),
        "cycle cpu": num("cycle_cpu_us"),
    }
pairs = sorted(r for (s, r) in runs if s == "plain" and ("record", r) in runs)
if not pairs:
    sys.exit("no complete round")
rng = random.Random(27)
def q(xs, p):  # linear-interpolated quantile
    xs = sorted(xs)
    k = (len(xs) - 1) * p
    lo = int(k)
    return xs[lo] + (xs[min(lo + 1, len(xs) - 1)] - xs[lo]) * (k - lo)
def boot(stat, n=4000):  # 95 % interval of stat over rounds resampled with replacement
    vals = sorted(stat([rng.choice(pairs) for _ in pairs]) for _ in range(n))
    return vals[int(0.025 * n)], vals[int(0.975 * n) - 1]
print(f"{len(pairs)} rounds; per round record / plain:")
keys = ["exec p99", "exec p99.9", "compute p50", "compute p99", "compute p99.9", "compute mean"]
print("round  " + "  ".join(f"{k:>18}" for k in keys) + "   missed plain/record")
for r in pairs:
    a, b = runs[("plain", r)], runs[("record", r)]
    cells = [f"{a[k]:6.1f}/{b[k]:6.1f} {b[k] / a[k]:4.2f}" for k in keys]
    print(f"{r:>5}  " + "  ".join(f"{c:>18}" for c in cells) + f"   {a['missed']:5.0f} / {b['missed']:5.0f}")
print()
print(f"{'':<16} {'plain (median)':>14} {'record (median)':>15} {'ratio: median':>13} {'quartiles':>11} {'range':>11} {'95 % interval':>15}")
verdict = {}
for k in keys + ["exec p50", "plant sync p99", "cycle cpu"]:
    # Rounds where a figure is missing on either side (a sample that failed: nan) are left out.
    ok = [r for r in pairs if runs[("record", r)][k] == runs[("record", r)][k]
          and runs[("plain", r)][k] == runs[("plain", r)][k] and runs[("plain", r)][k] > 0]
    if not ok:
        print(f"{k:<16} no round with both sides")
        continue
    ratio = lambda r: runs[("record", r)][k] / runs[("plain", r)][k]
    ratios = [ratio(r) for r in ok]
    vals = sorted(statistics.median(ratio(rng.choice(ok)) for _ in ok) for _ in range(4000))
    lo, hi = vals[100], vals[3899]
    verdict[k] = (statistics.median(ratios), lo, hi)
    print(f"{k:<16} {statistics.median(runs[('plain', r)][k] for r in ok):14.1f} "
          f"{statistics.median(runs[('record', r)][k] for r in ok):15.1f} {statistics.median(ratios):13.3f} "
          f"{q(ratios, .25):5.2f}-{q(ratios, .75):4.2f} {min(ratios):5.2f}-{max(ratios):4.2f} {lo:7.3f}-{hi:6.3f}"
          + (f"  ({len(ok)} rounds)" if len(ok) < len(pairs) else ""))
tot = lambda side, ps: sum(runs[(side, r)]["missed"] for r in ps)
mp, mr = tot("plain", pairs), tot("record", pairs)
lo, hi = boot(lambda ps: tot("record", ps) / max(tot("plain", ps), 1))
more = sum(runs[("record", r)]["missed"] > runs[("plain", r)]["missed"] for r in pairs)
print(f"missed feedback: total plain {mp:.0f}, record {mr:.0f}, ratio {mr / max(mp, 1):.3f} (95 % interval {lo:.3f}-{hi:.3f}); "
      f"record missed more in {more} of {len(pairs)} rounds")
print(f"feedback in time, median share: plain {statistics.median(runs[('plain', r)]['on_time'] for r in pairs):.4f}, "
      f"record {statistics.median(runs[('record', r)]['on_time'] for r in pairs):.4f}")
print(f"overruns: total plain {sum(runs[('plain', r)]['overruns'] for r in pairs):.0f}, "
      f"record {sum(runs[('record', r)]['overruns'] for r in pairs):.0f}")
def say(name, m, lo, hi):
    v = "met" if hi <= 1.05 else ("NOT met" if lo > 1.05 else "not shown (the interval spans 1.05)")
    print(f"criterion {name} <= 1.05 x plain: median ratio {m:.3f}, 95 % interval {lo:.3f}-{hi:.3f}: {v}")
for k in ("compute p99", "compute p99.9", "compute mean"):
    say(k, *verdict[k])
m, lo2, hi2 = verdict["exec p99"]
print(f"(exec p99, bimodal, for the issue's name: median ratio {m:.3f}, 95 % interval {lo2:.3f}-{hi2:.3f})")
if lo > 1:
    print(f"missed feedback: recording misses more (total ratio interval {lo:.3f}-{hi:.3f} above 1)")
else:
    print(f"missed feedback: no extra detected (total ratio interval {lo:.3f}-{hi:.3f} holds 1; up to "
          f"{max(hi - 1, 0) * 100:+.0f} % not excluded)")
PY
echo "runs in $out"
