"use strict";
const $ = (id) => document.getElementById(id);
const COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"];
function authHeaders(h) {
  const t = $("token").value.trim();
  if (t) h["Authorization"] = "Bearer " + t;
  return h;
}

// ---- status ----
async function refreshStatus() {
  try {
    const r = await fetch("status");
    $("status").textContent = JSON.stringify(await r.json(), null, 2);
  } catch (e) { $("status").textContent = "status unavailable: " + e; }
}
setInterval(refreshStatus, 2000); refreshStatus();

// ---- live plot ----
let es = null, names = [], series = [], times = [];
async function loadSignals() {
  const r = await fetch("signals");
  const sigs = await r.json();
  const box = $("signals");
  box.textContent = "";
  sigs.forEach((s, i) => {
    const l = document.createElement("label");
    const c = document.createElement("input");
    c.type = "checkbox"; c.value = s.name; c.checked = i < 2;
    l.appendChild(c);
    l.appendChild(document.createTextNode(" " + s.name + (s.unit ? " [" + s.unit + "]" : "")));
    l.title = s.description;
    box.appendChild(l);
  });
}
function stopStream() { if (es) { es.close(); es = null; } $("go").textContent = "Start"; }
function startStream() {
  const chosen = [...document.querySelectorAll("#signals input:checked")].map((c) => c.value);
  if (!chosen.length) { $("streamInfo").textContent = "choose a signal"; return; }
  const dec = Math.max(1, parseInt($("dec").value || "1", 10));
  es = new EventSource("stream?signals=" + encodeURIComponent(chosen.join(",")) + "&decimation=" + dec);
  $("go").textContent = "Stop";
  es.addEventListener("meta", (ev) => {
    const m = JSON.parse(ev.data);
    names = m.signals; series = names.map(() => []); times = [];
    const lg = $("legend"); lg.textContent = "";
    names.forEach((n, i) => { const s = document.createElement("span"); s.style.color = COLORS[i % COLORS.length]; s.textContent = "■ " + n; lg.appendChild(s); });
  });
  es.addEventListener("sample", (ev) => {
    const s = JSON.parse(ev.data);
    const win = Math.max(10, parseInt($("win").value || "500", 10));
    times.push(s.time_s);
    s.values.forEach((v, i) => series[i] && series[i].push(v === null ? NaN : v));
    while (times.length > win) { times.shift(); series.forEach((a) => a.shift()); }
    $("streamInfo").textContent = "cycle " + s.cycle;
  });
  es.addEventListener("lagged", (ev) => { $("streamInfo").textContent = "lagged: " + ev.data; });
  es.onerror = () => { $("streamInfo").textContent = "stream error (retrying)"; };
}
$("go").onclick = () => (es ? stopStream() : startStream());

function draw() {
  const cv = $("plot"), g = cv.getContext("2d");
  const W = cv.width, H = cv.height, L = 60, R = 10, T = 10, B = 24;
  g.clearRect(0, 0, W, H);
  let lo = Infinity, hi = -Infinity;
  series.forEach((a) => a.forEach((v) => { if (isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); } }));
  if (times.length > 1 && isFinite(lo)) {
    if (hi - lo < 1e-12) { hi += 1; lo -= 1; }
    const pad = (hi - lo) * 0.05; lo -= pad; hi += pad;
    const t0 = times[0], t1 = times[times.length - 1] || t0 + 1;
    const X = (t) => L + (W - L - R) * (t - t0) / Math.max(1e-12, t1 - t0);
    const Y = (v) => T + (H - T - B) * (1 - (v - lo) / (hi - lo));
    g.strokeStyle = "#e3e3e8"; g.fillStyle = "#555"; g.font = "11px sans-serif"; g.lineWidth = 1;
    for (let k = 0; k <= 4; k++) {
      const v = lo + (hi - lo) * k / 4, y = Y(v);
      g.beginPath(); g.moveTo(L, y); g.lineTo(W - R, y); g.stroke();
      g.fillText(v.toPrecision(4), 4, y + 4);
    }
    g.fillText(t0.toFixed(3) + " s", L, H - 6);
    g.fillText(t1.toFixed(3) + " s", W - R - 60, H - 6);
    series.forEach((a, i) => {
      g.strokeStyle = COLORS[i % COLORS.length]; g.lineWidth = 1.5; g.beginPath();
      let pen = false;
      a.forEach((v, j) => {
        if (!isFinite(v)) { pen = false; return; }
        const x = X(times[j]), y = Y(v);
        if (pen) g.lineTo(x, y); else { g.moveTo(x, y); pen = true; }
      });
      g.stroke();
    });
  }
  requestAnimationFrame(draw);
}
requestAnimationFrame(draw);

// ---- parameters ----
let pversion = null, pspecs = [];
async function loadParams() {
  const r = await fetch("params");
  const p = await r.json();
  pversion = p.version; pspecs = p.params;
  $("pver").textContent = "version " + p.version + (p.running ? " · cycle running" : " · cycle stopped");
  const tb = $("ptable"); tb.textContent = "";
  for (const s of p.params) {
    const tr = document.createElement("tr");
    const name = document.createElement("td"); name.textContent = s.name; name.title = s.description;
    if (!s.writable_while_running) { const ro = document.createElement("div"); ro.className = "ro"; ro.textContent = "stopped only"; name.appendChild(ro); }
    const cell = document.createElement("td");
    let inp;
    if (s.type === "bool") { inp = document.createElement("input"); inp.type = "checkbox"; inp.checked = !!s.value; }
    else if (s.type === "enum") {
      inp = document.createElement("select");
      for (const m of s.enum) { const o = document.createElement("option"); o.value = o.textContent = m; inp.appendChild(o); }
      inp.value = s.value;
    } else {
      inp = document.createElement("input"); inp.type = "number"; inp.step = s.type === "i64" ? "1" : "any";
      if (s.min !== null) inp.min = s.min; if (s.max !== null) inp.max = s.max; inp.value = s.value;
    }
    inp.dataset.name = s.name; inp.dataset.type = s.type; inp.dataset.orig = JSON.stringify(s.value);
    cell.appendChild(inp);
    const unit = document.createElement("td"); unit.className = "unit"; unit.textContent = s.unit;
    const range = document.createElement("td"); range.className = "range";
    range.textContent = s.type === "enum" || s.type === "bool" ? "" : "[" + (s.min ?? "-∞") + ", " + (s.max ?? "∞") + "]";
    tr.append(name, cell, unit, range); tb.appendChild(tr);
  }
}
function readInput(inp) {
  if (inp.dataset.type === "bool") return inp.checked;
  if (inp.dataset.type === "enum") return inp.value;
  const n = Number(inp.value);
  return inp.value.trim() === "" ? inp.value : n;
}
$("pform").onsubmit = async (ev) => {
  ev.preventDefault();
  const batch = {};
  document.querySelectorAll("#ptable [data-name]").forEach((inp) => {
    const v = readInput(inp);
    if (JSON.stringify(v) !== inp.dataset.orig) batch[inp.dataset.name] = v;
  });
  const msg = $("pmsg");
  if (!Object.keys(batch).length) { msg.className = "msg"; msg.textContent = "nothing changed"; return; }
  const r = await fetch("params", { method: "PATCH", headers: authHeaders({ "Content-Type": "application/json", "If-Match": '"' + pversion + '"' }), body: JSON.stringify(batch) });
  const body = await r.json();
  if (r.ok) {
    msg.className = "msg ok";
    msg.textContent = "version " + body.version + ": " + body.changed.join(", ") +
      (body.applied === "cycle" ? " at cycle " + body.applied_cycle + " (t = " + body.applied_time_s + " s)" : " (" + body.applied + ")");
  } else {
    msg.className = "msg err";
    msg.textContent = r.status + " " + body.message;
  }
  loadParams();
};
$("reload").onclick = loadParams;

loadSignals(); loadParams();
