"use strict";
// The rig's live view: streaming panes (uPlot), status, capture and parameter panels. Served
// by the process itself; talks only to it and, with --http-peer, to the peer's GET endpoints.
const $ = (id) => document.getElementById(id);
const PEER = document.body.dataset.peer || "";
const TITLE = document.body.dataset.title || "";
const PALETTE = ["#4fc3f7", "#ff8a65", "#9ccc65", "#ce93d8", "#ffd54f", "#f06292", "#4db6ac", "#b0bec5"];
const MAX_POINTS = 60000; // per source: ~120 s at 500 samples/s
const el = (tag, cls, text) => {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text;
  return e;
};
function authHeaders(h) {
  const t = $("token").value.trim();
  if (t) h["Authorization"] = "Bearer " + t;
  return h;
}
const fmt = (v, d = 4) => (v === null || v === undefined || !isFinite(v) ? "–" : Math.abs(v) >= 1e5 || (Math.abs(v) < 1e-3 && v !== 0) ? v.toExponential(2) : Number(v.toPrecision(d)).toString());

// Runs an async handler; a failure (the process gone, a network error) is shown in `msgId`
// instead of becoming an unhandled rejection.
const guard = (fn, msgId) => async (...a) => {
  try { return await fn(...a); } catch (e) { if (msgId) { $(msgId).className = "msg err"; $(msgId).textContent = String(e); } }
};

// ---------------------------------------------------------------- sources (SSE streams)
// A source is this process ("") or the peer (PEER). Samples are kept in plain arrays.
function makeSource(base, label) {
  return { base, label, signals: [], unit: {}, es: null, names: [], t: [], cols: {}, last: null, rate: 0, count: 0, offset: null, error: "" };
}
const local = makeSource("", TITLE);
const peer = PEER ? makeSource(PEER, "peer") : null;

async function loadSignals(src) {
  const r = await fetch(src.base + (src.base ? "/" : "") + "signals");
  if (!r.ok) throw new Error("signals: HTTP " + r.status);
  src.signals = await r.json();
  for (const s of src.signals) src.unit[s.name] = s.unit;
}

function openStream(src, names) {
  if (src.es) { src.es.close(); src.es = null; }
  // Same signals (a new decimation): keep what was received.
  const same = names.join() === src.names.join();
  if (!same) { src.names = []; src.t = []; src.cols = {}; src.offset = null; }
  if (!names.length) return;
  const dec = Math.max(1, parseInt($("dec").value || "1", 10));
  const url = src.base + (src.base ? "/" : "") + "stream?signals=" + encodeURIComponent(names.join(",")) + "&decimation=" + dec;
  const es = new EventSource(url);
  src.es = es;
  es.addEventListener("meta", (ev) => {
    const m = JSON.parse(ev.data);
    if (m.signals.join() !== src.names.join() || !src.cols[m.signals[0]]) {
      src.names = m.signals; src.t = []; src.cols = {};
      for (const n of src.names) src.cols[n] = [];
    }
    src.error = "";
  });
  es.addEventListener("sample", (ev) => {
    const s = JSON.parse(ev.data);
    src.last = s; src.count++;
    if (src === peer) {
      // The two processes count the same SYNCs (target-rt sends one per cycle, the plant's
      // SYNC index counts them), so their times agree. Only if they differ by far more than
      // the streams' arrival jitter (a plant that served an earlier run) is the peer aligned
      // on arrival: the smoothed difference of the latest times.
      if (local.last) {
        const d = s.time_s - local.last.time_s;
        src.arrival = src.arrival === undefined ? d : src.arrival + 0.02 * (d - src.arrival);
        src.offset = Math.abs(src.arrival) < 5 ? 0 : src.arrival;
      }
      if (src.offset === null) return;
    }
    const t = src === peer ? s.time_s - src.offset : s.time_s;
    const tl = src.t.length ? src.t[src.t.length - 1] : -Infinity;
    src.t.push(Math.max(t, tl)); // the peer's smoothed offset must not step back in time
    src.names.forEach((n, i) => { const v = s.values[i]; src.cols[n].push(v === null ? null : v); });
    if (src.t.length > MAX_POINTS * 1.2) {
      const k = src.t.length - MAX_POINTS;
      src.t.splice(0, k);
      for (const n of src.names) src.cols[n].splice(0, k);
    }
    dirty = true;
  });
  es.addEventListener("lagged", (ev) => { src.error = "lagged " + JSON.parse(ev.data).skipped_samples; });
  es.onerror = () => { src.error = "stream interrupted (retrying)"; };
}

// ---------------------------------------------------------------- panes
let panes = []; // {title, sigs: [{src, name}], u, box, legendKey}
let paused = false, dirty = false, frozenAt = null;
let syncing = false;
const winS = () => Number($("win").value) || 10;
const sigKey = (s) => (s.src === peer ? "peer:" : "") + s.name;
const sigLabel = (s) => (s.src === peer ? "peer " : "") + s.name;
const unitOf = (s) => (s.src.unit[s.name] || "");

function colorFor(pane, i) { return PALETTE[i % PALETTE.length]; }

// The layout (panes, their signals, the window) is kept per process in localStorage.
const LAYOUT_KEY = "rig-live-layout:" + TITLE + (PEER ? "+peer" : "");
function saveLayout() {
  try {
    localStorage.setItem(LAYOUT_KEY, JSON.stringify({ win: $("win").value, panes: panes.map((p) => ({ title: p.title, sigs: p.sigs.map(sigKey) })) }));
  } catch (e) { /* storage disabled: nothing kept */ }
}
function loadLayout() {
  try { return JSON.parse(localStorage.getItem(LAYOUT_KEY) || "null"); } catch (e) { return null; }
}

function restartStreams() {
  saveLayout();
  const want = (src) => [...new Set(panes.flatMap((p) => p.sigs.filter((s) => s.src === src).map((s) => s.name)))];
  openStream(local, want(local));
  if (peer) openStream(peer, want(peer));
  // Capture-panel defaults follow what is plotted.
  syncCaptureSignals();
}

function wheelPlugin() {
  return {
    hooks: {
      ready: (u) => {
        u.over.addEventListener("wheel", (e) => {
          e.preventDefault();
          const { min, max } = u.scales.x;
          if (min === null || max === null) return;
          setPaused(true);
          const span = max - min;
          let lo, hi;
          if (e.shiftKey || Math.abs(e.deltaX) > Math.abs(e.deltaY)) {
            const d = (e.shiftKey ? e.deltaY : e.deltaX) > 0 ? span * 0.1 : -span * 0.1;
            lo = min + d; hi = max + d;
          } else {
            const at = u.posToVal(e.offsetX, "x");
            const f = e.deltaY > 0 ? 1.25 : 0.8;
            lo = at - (at - min) * f; hi = at + (max - at) * f;
          }
          setAllX(lo, hi);
        }, { passive: false });
      },
    },
  };
}

function setAllX(lo, hi, except) {
  syncing = true;
  for (const p of panes) if (p.u && p.u !== except) p.u.setScale("x", { min: lo, max: hi });
  syncing = false;
}

// Tick labels with as many decimals as the tick spacing needs, no thousands separators.
function tickFmt(u, splits, ax, space, incr) {
  const d = Math.max(0, Math.min(9, -Math.floor(Math.log10(incr || 1) + 1e-9)));
  return splits.map((v) => (v === null ? "" : v.toFixed(d)));
}

// Axes and series for signals with `units`: one y scale per unit, the first on the left,
// the second on the right (more units share the first axis' side, unlabelled).
const AX = { stroke: "#9aa3ad", grid: { stroke: "#2a3039", width: 1 }, ticks: { stroke: "#2a3039" }, labelSize: 18, font: "11px system-ui", labelFont: "11px system-ui", values: tickFmt };
function unitAxes(units, xLabel) {
  const list = [...new Set(units.map((u) => u || "1"))];
  const axes = [{ ...AX, label: xLabel }];
  list.forEach((u, i) => axes.push({ ...AX, scale: u, label: u === "1" ? "" : u, size: 64, side: i === 1 ? 1 : 3, grid: { ...AX.grid, show: i === 0 } }));
  return axes;
}

function buildPlot(pane) {
  if (pane.u) { pane.u.destroy(); pane.u = null; }
  const width = Math.max(300, pane.plotBox.clientWidth || 800);
  const opts = {
    width, height: pane.height || 230,
    scales: { x: { time: false } },
    cursor: { sync: { key: "rig" }, drag: { x: true, y: false, setScale: false }, bind: { dblclick: () => null } },
    legend: { live: true },
    axes: unitAxes(pane.sigs.map(unitOf), "time [s]"),
    series: [
      { label: "t [s]", value: (u, v) => (v === null || v === undefined ? "–" : v.toFixed(4)) },
      ...pane.sigs.map((s, i) => ({
        label: sigLabel(s) + (unitOf(s) ? " [" + unitOf(s) + "]" : ""),
        scale: unitOf(s) || "1",
        stroke: colorFor(pane, i), width: 1.5, spanGaps: true, points: { show: false },
        dash: s.src === peer ? [6, 3] : undefined,
        value: (u, v) => fmt(v),
      })),
    ],
    hooks: {
      // A drag selects a time span: freeze and show it in every pane.
      setSelect: [(u) => {
        if (u.select.width < 3) return;
        const lo = u.posToVal(u.select.left, "x"), hi = u.posToVal(u.select.left + u.select.width, "x");
        u.setSelect({ left: 0, top: 0, width: 0, height: 0 }, false);
        setPaused(true);
        setAllX(lo, hi);
      }],
    },
    plugins: [wheelPlugin()],
  };
  pane.u = new uPlot(opts, paneData(pane, paused), pane.plotBox);
  pane.u.over.addEventListener("dblclick", showAll);
  pane.u.over.addEventListener("mouseenter", () => { pane.hover = true; });
  pane.u.over.addEventListener("mouseleave", () => { pane.hover = false; });
}

// Binary search: first index with t[i] >= x.
function lowerBound(t, x) { let lo = 0, hi = t.length; while (lo < hi) { const m = (lo + hi) >> 1; if (t[m] < x) lo = m + 1; else hi = m; } return lo; }

function sliceSrc(src, names, t0) {
  const i0 = t0 === null ? 0 : Math.max(0, lowerBound(src.t, t0) - 1);
  return [src.t.slice(i0), ...names.map((n) => (src.cols[n] || []).slice(i0))];
}

// Joined with the peer's, each stream's samples fall between the other's: interpolate linearly
// between them, so that lines and the cursor read a value at every time (not past the last).
function fillGaps(t, col) {
  const out = Array.from(col);
  let prev = -1;
  for (let i = 0; i < out.length; i++) {
    if (out[i] === null || out[i] === undefined) continue;
    if (prev >= 0 && i - prev > 1) for (let k = prev + 1; k < i; k++) out[k] = out[prev] + (out[i] - out[prev]) * (t[k] - t[prev]) / (t[i] - t[prev]);
    prev = i;
  }
  return out;
}

// The last index at which every series has a value (a stream may lag the other a little).
function lastFull(d) {
  const n = d[0].length;
  for (let i = n - 1; i >= Math.max(0, n - 500); i--) if (d.every((c) => c[i] !== null && c[i] !== undefined)) return i;
  return n - 1;
}

function paneData(pane, all) {
  const t1 = local.t.length ? local.t[local.t.length - 1] : (peer && peer.t.length ? peer.t[peer.t.length - 1] : 0);
  const t0 = all ? null : t1 - winS();
  const ls = pane.sigs.filter((s) => s.src === local).map((s) => s.name);
  const ps = pane.sigs.filter((s) => s.src === peer).map((s) => s.name);
  let data;
  if (!ps.length) data = sliceSrc(local, ls, t0);
  else if (!ls.length) data = sliceSrc(peer, ps, t0);
  else {
    data = uPlot.join([sliceSrc(local, ls, t0), sliceSrc(peer, ps, t0)]);
    for (let c = 1; c < data.length; c++) data[c] = fillGaps(data[0], data[c]);
  }
  // Reorder columns into the pane's order (join puts local first, then peer).
  const order = [...ls.map((n) => "l" + n), ...ps.map((n) => "p" + n)];
  const out = [data[0]];
  for (const s of pane.sigs) out.push(data[1 + order.indexOf((s.src === peer ? "p" : "l") + s.name)] || []);
  return out;
}

function addPane(title, sigs) {
  const pane = { title, sigs, u: null };
  const box = el("div", "pane");
  const head = el("div", "pane-head");
  const t = el("span", "pane-title", title);
  t.title = "click to rename";
  t.onclick = () => { const n = prompt("Pane title", pane.title); if (n) { pane.title = n; t.textContent = n; saveLayout(); } };
  head.appendChild(t);
  const chips = el("span", "chips");
  head.appendChild(chips);
  const add = el("select", "addsig");
  head.appendChild(add);
  head.appendChild(el("span", "grow"));
  const tall = el("button", "x", "↕"); tall.type = "button"; tall.title = "taller / shorter";
  tall.onclick = () => { pane.height = (pane.height || 230) === 230 ? 380 : 230; buildPlot(pane); };
  head.appendChild(tall);
  const close = el("button", "x", "×"); close.type = "button"; close.title = "remove pane";
  close.onclick = () => { pane.u && pane.u.destroy(); box.remove(); panes = panes.filter((p) => p !== pane); restartStreams(); };
  head.appendChild(close);
  box.appendChild(head);
  pane.plotBox = el("div", "plot");
  box.appendChild(pane.plotBox);
  $("panes").appendChild(box);
  pane.box = box; pane.chips = chips; pane.add = add;
  add.onchange = () => {
    const v = add.value; add.value = "";
    if (!v) return;
    const src = v.startsWith("peer:") ? peer : local;
    const name = v.replace(/^peer:/, "");
    if (!pane.sigs.some((s) => s.src === src && s.name === name)) { pane.sigs.push({ src, name }); refreshPane(pane); restartStreams(); }
  };
  panes.push(pane);
  refreshPane(pane);
  return pane;
}

function refreshPane(pane) {
  pane.chips.textContent = "";
  pane.sigs.forEach((s, i) => {
    const c = el("span", "chip" + (s.src === peer ? " peerchip" : ""));
    const sw = el("span", "sw"); sw.style.background = colorFor(pane, i);
    c.appendChild(sw);
    c.appendChild(document.createTextNode(sigLabel(s)));
    const desc = (s.src.signals.find((x) => x.name === s.name) || {}).description;
    c.title = (desc || "") + " — click to remove";
    c.onclick = () => { pane.sigs.splice(i, 1); refreshPane(pane); restartStreams(); };
    pane.chips.appendChild(c);
  });
  pane.add.textContent = "";
  const o0 = el("option", "", "+ signal"); o0.value = ""; pane.add.appendChild(o0);
  for (const src of [local, peer]) {
    if (!src) continue;
    const g = el("optgroup"); g.label = src === peer ? "peer (" + PEER + ")" : TITLE;
    for (const s of src.signals) {
      const o = el("option", "", s.name + (s.unit ? " [" + s.unit + "]" : ""));
      o.value = (src === peer ? "peer:" : "") + s.name; g.appendChild(o);
    }
    pane.add.appendChild(g);
  }
  buildPlot(pane);
}

// Paused, every pane holds the whole buffer (zoom and pan reach back), live only the window.
function showAll() {
  setPaused(true);
  for (const p of panes) if (p.u) p.u.setData(paneData(p, true));
}
function setPaused(p) {
  if (p && !paused) {
    for (const pn of panes) {
      if (!pn.u) continue;
      const { min, max } = pn.u.scales.x;
      pn.u.setData(paneData(pn, true), false);
      if (min !== null && max !== null) pn.u.setScale("x", { min, max });
    }
  }
  paused = p;
  $("pause").textContent = p ? "Resume" : "Pause";
  $("pause").classList.toggle("active", p);
  if (!p) dirty = true;
}
$("pause").onclick = () => setPaused(!paused);
document.addEventListener("keydown", (e) => {
  if (e.key === " " && !/INPUT|SELECT|TEXTAREA|BUTTON/.test(document.activeElement.tagName)) { e.preventDefault(); setPaused(!paused); }
});
$("addPane").onclick = () => addPane("Pane " + (panes.length + 1), []);
$("dec").onchange = () => { $("decAuto").checked = false; restartStreams(); };
// Auto decimation: about 250 samples/s whatever the cycle rate (lockstep runs unpaced).
// From the cycle rate (an unpaced lockstep run is far faster than real time).
function autoDecimation() {
  if (!$("decAuto").checked || !(cycleRate > 0)) return;
  const cur = Number($("dec").value) || 1;
  const want = Math.max(1, Math.round(cycleRate / 250));
  if (want > cur * 2 || want < cur / 2) { $("dec").value = want; restartStreams(); }
}
$("win").onchange = () => { dirty = true; saveLayout(); };
$("resetView").onclick = () => {
  try { localStorage.removeItem(LAYOUT_KEY); } catch (e) { /* nothing kept */ }
  for (const p of panes) { if (p.u) p.u.destroy(); p.box.remove(); }
  panes = [];
  defaultPanes().then(restartStreams);
};
window.addEventListener("resize", () => { for (const p of panes) if (p.u) p.u.setSize({ width: Math.max(300, p.plotBox.clientWidth), height: p.height || 230 }); });

let lastCount = 0, lastRateT = performance.now(), lastRateCycle = null;
function frame() {
  if (!paused && dirty) {
    dirty = false;
    for (const p of panes) if (p.u) p.u.setData(paneData(p));
  }
  // Without the mouse over a plot its legend reads the latest values.
  if (!paused) for (const p of panes) if (p.u && !p.hover && p.u.data[0].length) p.u.setLegend({ idx: lastFull(p.u.data) });
  const now = performance.now();
  if (now - lastRateT > 1000) {
    local.rate = (local.count - lastCount) * 1000 / (now - lastRateT);
    if (local.last && lastRateCycle !== null && local.last.cycle > lastRateCycle) {
      const r = (local.last.cycle - lastRateCycle) * 1000 / (now - lastRateT);
      cycleRate = cycleRate > 0 ? 0.6 * cycleRate + 0.4 * r : r;
    }
    lastRateCycle = local.last ? local.last.cycle : null;
    lastCount = local.count; lastRateT = now;
    const parts = [];
    if (local.last) parts.push("cycle " + local.last.cycle + " · t " + local.last.time_s.toFixed(2) + " s · " + local.rate.toFixed(0) + " samples/s");
    if (local.error) parts.push(local.error);
    if (peer) parts.push(peer.last ? "peer t " + peer.last.time_s.toFixed(2) + " s" : "peer: waiting");
    if (peer && peer.error) parts.push(peer.error.slice(0, 60));
    $("streamInfo").textContent = parts.join(" · ");
  }
  setTimeout(() => requestAnimationFrame(frame), 40);
}

// ---------------------------------------------------------------- status
const BAD = ["overruns", "missed_feedback", "late_feedback", "send_errors", "malformed_frames", "physics_errors", "rx_rejected", "samples_dropped", "master_timeouts", "params_apply_errors", "tpdo_dropped"];
const history = {}; // timing key -> [p99...]
let lastStatusOk = 0, lastStatus = null, lastCycles = null, lastCyclesT = 0, cycleRate = 0;

function phaseClass(phase, state) {
  if (phase === "run" || (phase === undefined && state === "running")) return "pill ok";
  if (phase === "stopped" || state === "finished") return "pill bad";
  return "pill warn";
}

function cia402Class(s) {
  if (/operation_enabled|OperationEnabled/.test(s)) return "ok";
  if (/fault|Fault/.test(s)) return "bad";
  if (/quick|Quick/.test(s)) return "warn";
  return "idle";
}

function renderDrives(drives) {
  const box = $("drives");
  box.textContent = "";
  for (const d of drives || []) {
    const b = el("div", "drive " + cia402Class(d.cia402 || ""));
    b.dataset.node = d.node;
    const h = el("div", "dhead");
    h.appendChild(el("span", "dnode", "node " + d.node));
    h.appendChild(el("span", "dnmt", (d.nmt || "?").replace(/_/g, "-")));
    b.appendChild(h);
    b.appendChild(el("div", "dstate", (d.cia402 || "unknown").replace(/_/g, " ")));
    const kv = el("div", "dkv mono");
    const add = (k, v) => { if (v !== undefined && v !== null) { kv.appendChild(el("span", "k", k)); kv.appendChild(el("span", "v", String(v))); } };
    add("SW", d.statusword);
    add("ER", d.error_register);
    if (d.brake) add("brake", d.brake);
    if (d.lost) add("lost", d.lost);
    b.appendChild(kv);
    const emcy = d.last_emcy && d.last_emcy !== "0x0000" ? d.last_emcy + " " + (d.last_emcy_text || "") : "no EMCY";
    b.appendChild(el("div", "demcy" + (emcy === "no EMCY" ? " dim" : ""), emcy));
    box.appendChild(b);
  }
}

function spark(canvas, vals) {
  const g = canvas.getContext("2d"), W = canvas.width, H = canvas.height;
  g.clearRect(0, 0, W, H);
  if (vals.length < 2) return;
  const hi = Math.max(...vals), lo = Math.min(...vals, 0);
  g.strokeStyle = "#4fc3f7"; g.lineWidth = 1.2; g.beginPath();
  vals.forEach((v, i) => {
    const x = (i / (vals.length - 1)) * (W - 2) + 1, y = H - 2 - ((v - lo) / Math.max(1e-9, hi - lo)) * (H - 4);
    if (i) g.lineTo(x, y); else g.moveTo(x, y);
  });
  g.stroke();
}

function renderStatus(s) {
  const phase = s.phase, state = s.state;
  const p = $("phase");
  p.className = phaseClass(phase, state);
  p.textContent = (phase || state || "?").replace(/_/g, " ") + (s.mode ? " · " + s.mode : "");
  const cycles = s.cycles !== undefined ? s.cycles : s.syncs;
  const now = performance.now();
  // Without a stream, from the status (coarser: replies can arrive bunched).
  if (!local.last && lastCycles !== null && now - lastCyclesT > 300) {
    const r = (cycles - lastCycles) * 1000 / (now - lastCyclesT);
    cycleRate = cycleRate > 0 ? 0.7 * cycleRate + 0.3 * r : r;
  }
  lastCycles = cycles; lastCyclesT = now;
  $("hdrCycle").textContent = (s.cycles !== undefined ? "cycle " : "SYNC ") + cycles + " · " + cycleRate.toFixed(0) + "/s";
  autoDecimation();
  // Stop reason in words.
  const sr = $("stopReason");
  if (s.stop_message) { sr.className = "stop"; sr.textContent = "Run ended: " + s.stop_message; }
  else if (state === "finished") { sr.className = "stop"; sr.textContent = "Run finished."; }
  else sr.className = "stop hidden";
  renderDrives(s.drives);
  // Timing rows: every {p50, p99, max} object.
  const tb = $("timing");
  const keys = Object.keys(s).filter((k) => s[k] && typeof s[k] === "object" && "p99" in s[k]);
  if (tb.dataset.keys !== keys.join()) {
    tb.textContent = ""; tb.dataset.keys = keys.join();
    for (const k of keys) {
      const tr = el("tr"); tr.dataset.k = k;
      tr.appendChild(el("th", "", k.replace(/_us$/, "").replace(/_/g, " ") + " [µs]"));
      for (let i = 0; i < 3; i++) tr.appendChild(el("td", "mono"));
      const td = el("td"); const c = el("canvas"); c.width = 110; c.height = 22; td.appendChild(c); tr.appendChild(td);
      tb.appendChild(tr);
    }
  }
  for (const tr of tb.children) {
    const k = tr.dataset.k, v = s[k];
    tr.children[1].textContent = fmt(v.p50, 3); tr.children[2].textContent = fmt(v.p99, 3); tr.children[3].textContent = fmt(v.max, 3);
    const h = (history[k] = history[k] || []);
    h.push(v.p99); if (h.length > 120) h.shift();
    spark(tr.children[4].firstChild, h);
  }
  // Counters: plain numbers and the bus object.
  const box = $("counters");
  box.textContent = "";
  const flat = [];
  for (const [k, v] of Object.entries(s)) {
    if (typeof v === "number" && !["cycles", "syncs", "period_us", "axes"].includes(k)) flat.push([k, v]);
    else if (k === "bus" && v) for (const [bk, bv] of Object.entries(v)) flat.push(["bus " + bk, bv]);
  }
  if (s.period_us) flat.unshift(["period_us", s.period_us]);
  for (const [k, v] of flat) {
    const c = el("div", "ctr" + (BAD.some((b) => k.endsWith(b)) && v > 0 ? " warnv" : ""));
    c.appendChild(el("span", "k", k.replace(/_/g, " ")));
    c.appendChild(el("span", "v mono", String(v)));
    box.appendChild(c);
  }
  const applied = s.params_applied_cycle !== undefined ? ["cycle", s.params_applied_cycle] : ["SYNC", s.params_applied_sync];
  $("papplied").textContent = "In force: version " + s.params_version + (s.params_version ? " since " + applied[0] + " " + applied[1] : " (start values)");
  if (s.params_version !== undefined && pversion !== null && s.params_version > pversion && !pendingCount()) loadParams();
}

async function refreshStatus() {
  try {
    const r = await fetch("status");
    const s = await r.json();
    lastStatus = s; lastStatusOk = Date.now();
    $("banner").className = "banner hidden";
    renderStatus(s);
    $("statusAge").textContent = "";
  } catch (e) {
    if (lastStatus) {
      $("banner").className = "banner";
      $("banner").textContent = TITLE + " is not answering (process ended?). Last status " + new Date(lastStatusOk).toLocaleTimeString() + (lastStatus.stop_message ? ": " + lastStatus.stop_message : "") + ". Plots keep the data received.";
      $("phase").className = "pill bad"; $("phase").textContent = "gone";
    }
    $("statusAge").textContent = "(no answer)";
  }
}

// ---------------------------------------------------------------- capture
let capId = null, capTimer = null, capUplot = null;
function syncCaptureSignals() {
  const box = $("capSignals");
  const plotted = new Set(panes.flatMap((p) => p.sigs.filter((s) => s.src === local).map((s) => s.name)));
  if (!box.dataset.touched) for (const c of box.querySelectorAll("input")) c.checked = plotted.has(c.value);
  $("capSigCount").textContent = "(" + box.querySelectorAll("input:checked").length + " chosen)";
}
function buildCaptureForm() {
  const box = $("capSignals"); box.textContent = "";
  const trig = $("capTrig");
  for (const s of local.signals) {
    const l = el("label"); const c = el("input"); c.type = "checkbox"; c.value = s.name;
    c.onchange = () => { box.dataset.touched = "1"; syncCaptureSignals(); };
    l.appendChild(c); l.appendChild(document.createTextNode(" " + s.name)); l.title = s.description + (s.unit ? " [" + s.unit + "]" : "");
    box.appendChild(l);
    const o = el("option", "", s.name); o.value = s.name; trig.appendChild(o);
  }
}
$("capArm").onclick = guard(async () => {
  const sigs = [...document.querySelectorAll("#capSignals input:checked")].map((c) => c.value);
  const msg = $("capMsg");
  if (!sigs.length) { msg.className = "msg err"; msg.textContent = "choose at least one signal"; return; }
  const req = { signals: sigs, decimation: Number($("capDec").value) || 1, length: Number($("capLen").value) || 1 };
  if ($("capTrig").value) {
    req.trigger = { signal: $("capTrig").value, level: Number($("capLevel").value) || 0, edge: $("capEdge").value };
    req.pre_trigger = Number($("capPre").value) || 0;
  }
  const r = await fetch("captures", { method: "POST", headers: authHeaders({ "Content-Type": "application/json" }), body: JSON.stringify(req) });
  const b = await r.json();
  if (!r.ok) { msg.className = "msg err"; msg.textContent = r.status + " " + b.message; return; }
  msg.className = "msg"; msg.textContent = "";
  capId = b.id;
  pollCapture();
}, "capMsg");
async function pollCapture() {
  clearTimeout(capTimer);
  if (capId === null) return;
  try {
    const r = await fetch("captures/" + capId);
    const s = await r.json();
    if (!r.ok) throw new Error(s.message);
    const st = $("capState");
    st.textContent = "#" + s.id + " " + s.state; st.className = "badge " + s.state;
    $("capProg").max = s.length; $("capProg").value = s.samples;
    $("capInfo").textContent = s.samples + " / " + s.length + (s.trigger_cycle !== null ? " · trig cycle " + s.trigger_cycle : "") + (s.overflow ? " · overflow " + s.overflow : "");
    if (s.state === "done") { listCaptures(); plotCapture(s.id); return; }
  } catch (e) { $("capMsg").className = "msg err"; $("capMsg").textContent = String(e); }
  capTimer = setTimeout(pollCapture, 250);
}
const listCaptures = guard(async () => {
  const r = await fetch("captures");
  const { captures } = await r.json();
  const tb = $("capList"); tb.textContent = "";
  for (const c of captures.slice().reverse()) {
    const tr = el("tr");
    tr.appendChild(el("td", "mono", "#" + c.id));
    tr.appendChild(el("td", "badge " + c.state, c.state));
    tr.appendChild(el("td", "small dim", c.signals.length + " sig × " + c.samples));
    const td = el("td", "links");
    if (c.state === "done") {
      const p = el("button", "linkish", "plot"); p.type = "button"; p.onclick = () => plotCapture(c.id); td.appendChild(p);
      for (const ext of ["csv", "json"]) {
        const a = el("a", "dl", ext.toUpperCase()); a.href = "captures/" + c.id + "." + ext; a.download = "capture-" + c.id + "." + ext; a.dataset.ext = ext; td.appendChild(a);
      }
    }
    tr.appendChild(td);
    tb.appendChild(tr);
  }
}, "capMsg");
const plotCapture = guard(async (id) => {
  const r = await fetch("captures/" + id + ".json");
  if (!r.ok) return;
  const c = await r.json();
  const names = c.status.signals;
  const box = $("capPlotBox"); box.className = "pane";
  $("capPlotTitle").textContent = "Capture #" + id + " · " + c.time_s.length + " samples" + (c.status.trigger ? " · trigger " + c.status.trigger.signal + " " + c.status.trigger.edge + " " + c.status.trigger.level + " at cycle " + c.status.trigger_cycle : "");
  if (capUplot) capUplot.destroy();
  const t0 = c.status.trigger_time_s || 0;
  const opts = {
    width: Math.max(300, $("capPlot").clientWidth || 800), height: 260,
    scales: { x: { time: false } }, legend: { live: true },
    axes: unitAxes(names.map((n) => local.unit[n]), c.status.trigger ? "time from trigger [s]" : "time [s]"),
    series: [{ label: "t [s]", value: (u, v) => (v === null ? "–" : v.toFixed(4)) },
      ...names.map((n, i) => ({ label: n + (local.unit[n] ? " [" + local.unit[n] + "]" : ""), scale: local.unit[n] || "1", stroke: PALETTE[i % PALETTE.length], width: 1.5, value: (u, v) => fmt(v) }))],
  };
  capUplot = new uPlot(opts, [c.time_s.map((t) => t - t0), ...names.map((n) => c.data[n])], $("capPlot"));
  box.dataset.id = id;
}, "capMsg");
$("capPlotClose").onclick = () => { $("capPlotBox").className = "pane hidden"; if (capUplot) { capUplot.destroy(); capUplot = null; } };

// ---------------------------------------------------------------- parameters
const GROUPS = [
  ["FMU parameters", /^fmu\./],
  ["Control loop", /^(kp_pos|kv|ki|torque_limit|velocity_filter_hz|gravity_ff|torque_rate_limit)$/],
  ["Reference", /^ref_/],
  ["Observers and estimate", /^(observer_g|discretization|ktn|jn|estimator|compensate_)/],
  ["Friction model", /^(friction_kind|fc_|fs_|vs_|b_|sigma|k$)/],
  ["Gravity model", /^gravity_amplitude$/],
  ["Mechanics", /inertia/],
  ["Sensors", /noise|bias|cutoff|encoder_counts_per_rev/],
  ["Loads", /^load_/],
  ["Fault injection", /^fault_/],
  ["Bus impairment", /^tpdo_drop/],
  ["Safety and supervision", /^(feedback_loss|stall_budget|max_consecutive|max_feedback|intruder_)/],
  ["Drive configuration (bring-up)", /^(period_us|max_torque|max_current|abort_conn|consumer_time|rpdo_deadline|comm_cycle|sync_timeout)/],
];
const groupOf = (name) => (GROUPS.find(([, re]) => re.test(name)) || ["Other"])[0];
let pversion = null, pspecs = [], prunning = false;
const openGroups = new Set(["FMU parameters", "Control loop", "Reference", "Observers and estimate", "Friction", "Loads", "Sensors"]);

const short = (v, inf) => (v === null || v === undefined ? inf : Math.abs(v) >= 1e6 ? v.toExponential(0).replace("+", "") : String(v));
function valueText(s, v) { return s.type === "f64" ? fmt(v, 6) : String(v); }
function effectOf(s) {
  if (!s.writable_while_running && prunning) return "refused (409) while the cycle runs: set it at start";
  if (!s.writable_while_running) return "in force when the cycle starts";
  if (/one-shot/i.test(s.description)) return "fires once at the cycle it is applied at";
  if (/restart/i.test(s.description)) return "applied at the next cycle boundary; restarts the observers";
  if (/^fault_/.test(s.name)) return "injects the fault from the next SYNC";
  return "applied at the next cycle boundary";
}

const loadParams = guard(async () => {
  const r = await fetch("params");
  const p = await r.json();
  pversion = p.version; pspecs = p.params; prunning = p.running;
  $("pver").textContent = "version " + p.version + (p.running ? " · cycle running" : " · cycle stopped");
  const box = $("pgroups");
  for (const d of box.querySelectorAll("details")) if (d.open) openGroups.add(d.dataset.g); else openGroups.delete(d.dataset.g);
  box.textContent = "";
  const byGroup = new Map();
  for (const s of p.params) { const g = groupOf(s.name); if (!byGroup.has(g)) byGroup.set(g, []); byGroup.get(g).push(s); }
  const order = [...GROUPS.map(([g]) => g), "Other"].filter((g) => byGroup.has(g));
  for (const g of order) {
    const det = el("details", "pgroup"); det.dataset.g = g; det.open = openGroups.has(g);
    const sum = el("summary", "", g); const cnt = el("span", "gcount dim"); sum.appendChild(cnt); det.appendChild(sum);
    const tb = el("table", "ptable"); const body = el("tbody");
    let diff = 0;
    for (const s of byGroup.get(g)) {
      const tr = el("tr"); tr.dataset.name = s.name;
      const name = el("td", "pname", s.name); name.title = s.description;
      if (!s.writable_while_running) name.appendChild(el("span", "ro", " stopped only"));
      const cell = el("td");
      let inp;
      if (s.type === "bool") { inp = el("input"); inp.type = "checkbox"; inp.checked = !!s.value; }
      else if (s.type === "enum") {
        inp = el("select");
        for (const m of s.enum) { const o = el("option", "", m); o.value = m; inp.appendChild(o); }
        inp.value = s.value;
      } else {
        inp = el("input"); inp.type = "number"; inp.step = s.type === "i64" ? "1" : "any"; inp.className = "pnum";
        if (s.min !== null) inp.min = s.min; if (s.max !== null) inp.max = s.max; inp.value = s.value;
      }
      inp.dataset.name = s.name; inp.dataset.type = s.type; inp.dataset.orig = JSON.stringify(s.value);
      if (!s.writable_while_running && p.running) inp.disabled = false; // server refuses with the reason
      inp.oninput = inp.onchange = updatePending;
      cell.appendChild(inp);
      if (/cob_id|emcy_code/.test(s.name)) {
        const hx = el("span", "hex mono");
        const show = () => { const n = Number(inp.value); hx.textContent = Number.isInteger(n) && n > 0 ? "0x" + n.toString(16).toUpperCase() : ""; };
        inp.addEventListener("input", show); show();
        cell.appendChild(hx);
      }
      const unit = el("td", "unit", s.unit);
      const range = el("td", "range", s.type === "enum" || s.type === "bool" ? "" : "[" + short(s.min, "-∞") + ", " + short(s.max, "∞") + "]");
      if (JSON.stringify(s.value) !== JSON.stringify(s.default)) {
        tr.classList.add("changed"); diff++;
        range.appendChild(el("div", "def", "default " + valueText(s, s.default)));
      }
      tr.append(name, cell, unit, range);
      tr.title = s.description;
      body.appendChild(tr);
    }
    cnt.textContent = " " + byGroup.get(g).length + (diff ? " · " + diff + " changed from default" : "");
    tb.appendChild(body); det.appendChild(tb); box.appendChild(det);
  }
  applyFilter();
  updatePending();
}, "pmsg");
function readInput(inp) {
  if (inp.dataset.type === "bool") return inp.checked;
  if (inp.dataset.type === "enum") return inp.value;
  return inp.value.trim() === "" ? inp.value : Number(inp.value);
}
function pendingBatch() {
  const batch = {};
  document.querySelectorAll("#pgroups [data-name][data-type]").forEach((inp) => {
    const v = readInput(inp);
    if (JSON.stringify(v) !== inp.dataset.orig) batch[inp.dataset.name] = v;
  });
  return batch;
}
const pendingCount = () => Object.keys(pendingBatch()).length;
function updatePending() {
  const batch = pendingBatch();
  const box = $("ppending");
  document.querySelectorAll("#pgroups tr").forEach((tr) => tr.classList.toggle("pend", tr.dataset.name in batch));
  const names = Object.keys(batch);
  $("papply").textContent = names.length ? "Apply " + names.length + " change" + (names.length > 1 ? "s" : "") : "Apply changes";
  if (!names.length) { box.className = "pending hidden"; return; }
  box.className = "pending"; box.textContent = "";
  box.appendChild(el("div", "ph", "Pending (one atomic batch, If-Match version " + pversion + "):"));
  for (const n of names) {
    const s = pspecs.find((x) => x.name === n);
    const line = el("div", "pl");
    line.appendChild(el("span", "mono", n + ": " + valueText(s, s.value) + " → " + valueText(s, batch[n]) + (s.unit ? " " + s.unit : "")));
    line.appendChild(el("span", "dim", " — " + effectOf(s)));
    box.appendChild(line);
  }
}
function applyFilter() {
  const q = $("pfilter").value.trim().toLowerCase();
  for (const d of document.querySelectorAll("#pgroups details")) {
    let any = false;
    for (const tr of d.querySelectorAll("tr")) {
      const hit = !q || tr.dataset.name.includes(q) || (tr.title || "").toLowerCase().includes(q);
      tr.classList.toggle("hidden", !hit); any = any || hit;
    }
    d.classList.toggle("hidden", !any);
    if (q && any) d.open = true;
  }
}
$("pfilter").oninput = applyFilter;
$("pform").onsubmit = (ev) => { ev.preventDefault(); submitParams(); };
const submitParams = guard(async () => {
  const batch = pendingBatch();
  const msg = $("pmsg");
  if (!Object.keys(batch).length) { msg.className = "msg"; msg.textContent = "nothing changed"; return; }
  const r = await fetch("params", { method: "PATCH", headers: authHeaders({ "Content-Type": "application/json", "If-Match": '"' + pversion + '"' }), body: JSON.stringify(batch) });
  const body = await r.json();
  if (r.ok) {
    msg.className = "msg ok";
    msg.textContent = "version " + body.version + ": " + body.changed.join(", ") +
      (body.applied === "cycle" ? " at cycle " + body.applied_cycle + " (t = " + Number(body.applied_time_s).toFixed(4) + " s)" : " (" + body.applied.replace(/_/g, " ") + ")");
  } else {
    msg.className = "msg err";
    msg.textContent = r.status + " " + body.message;
  }
  loadParams();
}, "pmsg");
$("pdiscard").onclick = () => loadParams();
$("reload").onclick = loadParams;

// ---------------------------------------------------------------- start
async function defaultPanes() {
  const saved = loadLayout();
  if (saved && saved.panes && saved.panes.length) {
    const known = (src, n) => src && src.signals.some((s) => s.name === n);
    $("win").value = saved.win || $("win").value;
    for (const p of saved.panes) {
      const sigs = p.sigs.map((k) => (k.startsWith("peer:") ? { src: peer, name: k.slice(5) } : { src: local, name: k })).filter((s) => known(s.src, s.name));
      addPane(p.title, sigs);
    }
    if (panes.length) return;
  }
  let view = { panes: [] };
  try { const r = await fetch("view"); if (r.ok) view = await r.json(); } catch (e) { /* older server: no /view */ }
  const known = (src, n) => src && src.signals.some((s) => s.name === n);
  let list = view.panes.map((p) => ({
    title: p.title,
    sigs: [...p.signals.filter((n) => known(local, n)).map((name) => ({ src: local, name })),
      ...(p.peer_signals || []).filter((n) => known(peer, n)).map((name) => ({ src: peer, name }))],
  })).filter((p) => p.sigs.length);
  if (!list.length) list = [{ title: "Signals", sigs: local.signals.slice(0, 2).map((s) => ({ src: local, name: s.name })) }];
  for (const p of list) addPane(p.title, p.sigs);
}

(async function start() {
  refreshStatus();
  setInterval(refreshStatus, 500);
  loadParams();
  try { await loadSignals(local); } catch (e) { $("streamInfo").textContent = String(e); }
  if (peer) { try { await loadSignals(peer); } catch (e) { peer.error = "peer unavailable"; } }
  buildCaptureForm();
  await defaultPanes();
  restartStreams();
  listCaptures();
  requestAnimationFrame(frame);
})();
