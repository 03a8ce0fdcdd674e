// Headless Chromium against a running target-rt and plant-emulator (each the other's
// --http-peer): both live views open on their default plots and draw data, a capture is armed,
// plotted and downloaded (CSV and JSON), a parameter batch goes through the form, a drive fault
// injected through the plant's form turns the drive badges (plant and target-rt) to fault and
// target-rt's page names the stop reason. Fails on any script error on the pages and on any
// request outside the two processes. Saves screenshots.
// Usage: node page_test.mjs TARGET_URL PLANT_URL ARTIFACT_DIR [DOCS_IMG_DIR]
import { chromium } from "playwright-core";
import { mkdtempSync, rmSync, readFileSync, mkdirSync, copyFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";

const targetUrl = process.argv[2] || "http://127.0.0.1:8701/";
const plantUrl = process.argv[3] || "http://127.0.0.1:8702/";
const artifacts = process.argv[4] || tmpdir();
const docsImg = process.argv[5] || "";
mkdirSync(artifacts, { recursive: true });
const origins = new Set([new URL(targetUrl).origin, new URL(plantUrl).origin]);

const results = [];
async function check(name, fn) {
  try {
    await fn();
    results.push([name, null]);
    console.log(`ok   ${name}`);
  } catch (e) {
    results.push([name, e]);
    console.log(`FAIL ${name}: ${e && e.message ? e.message : e}`);
  }
}
function assert(cond, msg) { if (!cond) throw new Error(msg); }
async function getJson(base, path) {
  const r = await fetch(new URL(path, base));
  assert(r.ok, `${path}: HTTP ${r.status}`);
  return r.json();
}
async function shot(page, name) {
  const file = join(artifacts, name);
  await page.evaluate(() => window.scrollTo(0, 0));
  await page.screenshot({ path: file });
  if (docsImg) { mkdirSync(docsImg, { recursive: true }); copyFileSync(file, join(docsImg, name)); }
}

const errors = [];
const outside = [];
function watch(page, label) {
  page.on("pageerror", (e) => errors.push(`${label}: ${e}`));
  // Console errors other than the browser's own network lines (an HTTP error status: the
  // refused PATCH below is one on purpose; a stream cut when a process ends); a missing asset
  // (404) counts as an error.
  page.on("console", (m) => { if (m.type() === "error" && !/^Failed to load resource/.test(m.text())) errors.push(`${label} console: ${m.text()}`); });
  page.on("response", (r) => { if (r.status() === 404) errors.push(`${label}: 404 ${r.url()}`); });
  page.on("request", (r) => {
    const u = new URL(r.url());
    const own = new URL(page.url() || "about:blank");
    if (u.protocol === "data:") return;
    if (!origins.has(u.origin)) outside.push(`${label}: ${r.method()} ${r.url()}`);
    // The peer is read only: GET of its signals and stream.
    else if (own.origin !== "null" && u.origin !== own.origin && !(r.method() === "GET" && /^\/(signals|stream)$/.test(u.pathname)))
      outside.push(`${label}: peer ${r.method()} ${r.url()}`);
  });
}

// Every default pane has data in every series, and its canvas changes over time.
async function plotsDraw(page, minPanes) {
  await page.waitForFunction((n) => typeof panes !== "undefined" && panes.length >= n &&
    panes.every((p) => p.u && p.u.data.length > 1 && p.u.data.slice(1).every((c) => c.filter((v) => v !== null && v !== undefined).length > 5)),
  minPanes, { timeout: 15000 });
  const snap = () => page.evaluate(() => panes.map((p) => p.u.ctx.canvas.toDataURL()));
  const a = await snap();
  await page.waitForTimeout(800);
  const b = await snap();
  assert(a.some((x, i) => x !== b[i]), "no pane redrew in 0.8 s");
  return page.evaluate(() => panes.map((p) => ({ title: p.title, sigs: p.sigs.map((s) => (s.src === peer ? "peer:" : "") + s.name) })));
}

async function armAndDownload(page, withTrigger, trigSignal, length) {
  await page.fill("#capLen", String(length));
  await page.fill("#capDec", "2");
  if (withTrigger) {
    await page.selectOption("#capTrig", trigSignal);
    await page.fill("#capLevel", "0");
    await page.selectOption("#capEdge", "either");
    await page.fill("#capPre", "50");
  } else {
    await page.selectOption("#capTrig", "");
  }
  await page.click("#capArm");
  await page.waitForFunction(() => /armed|triggered|done/.test(document.getElementById("capState").textContent), null, { timeout: 5000 });
  await page.waitForFunction(() => /done/.test(document.getElementById("capState").textContent), null, { timeout: 30000 });
  // The finished capture is plotted.
  await page.waitForFunction(() => !document.getElementById("capPlotBox").classList.contains("hidden") && capUplot && capUplot.data[0].length > 0, null, { timeout: 10000 });
  const id = await page.evaluate(() => Number(document.getElementById("capPlotBox").dataset.id));
  const sigs = await page.evaluate(() => [...document.querySelectorAll("#capSignals input:checked")].map((c) => c.value));
  assert(sigs.length > 0, "no capture signals chosen");
  const got = {};
  for (const ext of ["csv", "json"]) {
    const [dl] = await Promise.all([
      page.waitForEvent("download", { timeout: 10000 }),
      page.click(`#capList a[data-ext="${ext}"][href="captures/${id}.${ext}"]`),
    ]);
    got[ext] = readFileSync(await dl.path(), "utf8");
    assert(dl.suggestedFilename() === `capture-${id}.${ext}`, `file name ${dl.suggestedFilename()}`);
  }
  const rows = got.csv.trim().split("\n").filter((l) => !l.startsWith("#"));
  assert(rows[0].split(",").length === 2 + sigs.length, `CSV header ${rows[0]}`);
  assert(rows.length - 1 === length, `CSV has ${rows.length - 1} rows, want ${length}`);
  const j = JSON.parse(got.json);
  assert(j.time_s.length === length && Object.keys(j.data).length === sigs.length, "JSON shape");
  if (withTrigger) assert(j.status.trigger_cycle !== null, "no trigger cycle");
}

async function applyBatch(page, base, changes) {
  const before = await getJson(base, "params");
  for (const [name, v] of Object.entries(changes)) await page.fill(`#pgroups [data-name="${name}"][data-type]`, String(v));
  // The pending panel lists every change with its effect before it is applied.
  const pend = await page.textContent("#ppending");
  for (const name of Object.keys(changes)) assert(pend.includes(name + ":"), `pending panel lacks ${name}: ${pend}`);
  await page.click("#papply");
  await page.waitForFunction(() => /version \d+:/.test(document.getElementById("pmsg").textContent), null, { timeout: 10000 });
  const msg = await page.textContent("#pmsg");
  assert(/at cycle \d+/.test(msg), `not applied at a cycle: ${msg}`);
  const after = await getJson(base, "params");
  for (const [name, v] of Object.entries(changes)) assert(after.values[name] === v, `GET /params ${name} = ${after.values[name]}, want ${v}`);
  assert(after.version === before.version + 1, `one batch, one version: ${before.version} -> ${after.version}`);
  // The form marks values that differ from the defaults, and says since when they are in force.
  await page.waitForFunction((n) => document.querySelector(`#pgroups tr[data-name="${n}"]`).classList.contains("changed"), Object.keys(changes)[0], { timeout: 5000 });
  await page.waitForFunction((v) => document.getElementById("papplied").textContent.includes("version " + v + " since"), after.version, { timeout: 5000 });
}

const profile = mkdtempSync(join(tmpdir(), "rig-chromium-"));
let ctx;
try {
  ctx = await chromium.launchPersistentContext(profile, {
    executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
    headless: true,
    acceptDownloads: true,
    viewport: { width: 1600, height: 1250 },
    args: [
      "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
      "--disable-component-update", "--disable-sync", "--no-first-run",
    ],
  });
  const tp = ctx.pages()[0] || (await ctx.newPage());
  watch(tp, "target-rt");

  await check("target-rt: page loads with its title, panels and parameter form", async () => {
    const resp = await tp.goto(targetUrl, { waitUntil: "load" });
    assert(resp && resp.ok(), `GET / -> ${resp && resp.status()}`);
    assert((await tp.title()) === "target-rt", `title ${await tp.title()}`);
    await tp.waitForSelector('#pgroups input[data-name="kv"]', { timeout: 20000 });
    await tp.waitForSelector("#drives .drive", { timeout: 20000 });
  });

  await check("target-rt: default panes (reference vs angle, estimates vs sensor, peer truth) draw data", async () => {
    const p = await plotsDraw(tp, 3);
    const all = p.flatMap((x) => x.sigs);
    for (const s of ["x.theta_ref", "x.theta", "x.f_est", "x.f_sensor", "peer:x.force_true_n"]) assert(all.includes(s), `default view lacks ${s}: ${JSON.stringify(p)}`);
  });

  await check("target-rt: a drag zooms every pane and pauses; Resume returns to live", async () => {
    const box = await tp.locator(".pane .u-over").first().boundingBox();
    const span0 = await tp.evaluate(() => panes[0].u.scales.x.max - panes[0].u.scales.x.min);
    await tp.mouse.move(box.x + box.width * 0.3, box.y + box.height / 2);
    await tp.mouse.down();
    await tp.mouse.move(box.x + box.width * 0.5, box.y + box.height / 2, { steps: 5 });
    await tp.mouse.up();
    await tp.waitForFunction(() => paused && document.getElementById("pause").textContent === "Resume", null, { timeout: 5000 });
    const spans = await tp.evaluate(() => panes.map((p) => p.u.scales.x.max - p.u.scales.x.min));
    assert(spans.every((x) => x < span0 * 0.5 && Math.abs(x - spans[0]) < 1e-9), `zoom ${span0} -> ${spans}`);
    const frozen = await tp.evaluate(() => panes[0].u.scales.x.max);
    await tp.waitForTimeout(600);
    assert((await tp.evaluate(() => panes[0].u.scales.x.max)) === frozen, "paused view moved");
    await tp.click("#pause");
    await tp.waitForFunction((f) => !paused && panes[0].u.scales.x.max > f, frozen, { timeout: 5000 });
  });

  await check("target-rt: status panel shows run phase, timing and a badge per drive", async () => {
    await tp.waitForFunction(() => /run/.test(document.getElementById("phase").textContent), null, { timeout: 5000 });
    const badges = await tp.$$eval("#drives .drive", (d) => d.map((x) => x.className + " " + x.textContent));
    assert(badges.length === 2 && badges.every((b) => / ok /.test(b + " ") && /operation enabled/.test(b) && /operational/.test(b)), JSON.stringify(badges));
    const timing = await tp.textContent("#timing");
    assert(/exec/.test(timing) && /wake latency/.test(timing), timing);
  });

  await check("target-rt: a triggered capture is armed, plotted and downloaded as CSV and JSON", async () => {
    await armAndDownload(tp, true, "x.theta_ref", 300);
  });

  await check("target-rt: a parameter batch through the form takes effect at a cycle", async () => {
    const v = await getJson(targetUrl, "params");
    await applyBatch(tp, targetUrl, { kv: v.values.kv === 45 ? 46 : 45, kp_pos: v.values.kp_pos === 13 ? 14 : 13 });
  });

  await check("target-rt: an invalid value is refused with the reason and changes nothing", async () => {
    const before = await getJson(targetUrl, "params");
    await tp.fill('#pgroups [data-name="torque_limit"][data-type]', "-5");
    const underflow = await tp.evaluate(() => document.querySelector('#pgroups [data-name="torque_limit"][data-type]').validity.rangeUnderflow);
    assert(underflow, "the form accepted torque_limit = -5");
    await tp.evaluate(() => document.getElementById("pform").dispatchEvent(new Event("submit", { cancelable: true })));
    await tp.waitForFunction(() => document.getElementById("pmsg").className.includes("err"), null, { timeout: 10000 });
    const msg = await tp.textContent("#pmsg");
    assert(msg.includes("422") && msg.includes("torque_limit"), msg);
    const after = await getJson(targetUrl, "params");
    assert(after.version === before.version, "version changed");
    await tp.click("#pdiscard");
    await tp.waitForFunction(() => document.getElementById("ppending").classList.contains("hidden"), null, { timeout: 5000 });
  });

  await check("target-rt: the layout survives a reload; Default view restores the defaults", async () => {
    await tp.selectOption(".pane .addsig >> nth=0", "x.omega");
    await tp.waitForFunction(() => panes[0].sigs.some((s) => s.name === "x.omega"), null, { timeout: 5000 });
    await tp.reload({ waitUntil: "load" });
    await tp.waitForFunction(() => typeof panes !== "undefined" && panes.length >= 3 && panes[0].sigs.some((s) => s.name === "x.omega"), null, { timeout: 15000 });
    await tp.click("#resetView");
    await tp.waitForFunction(() => panes.length === 3 && !panes[0].sigs.some((s) => s.name === "x.omega"), null, { timeout: 10000 });
    await plotsDraw(tp, 3);
    // The capture list comes back from the server after the reload.
    await tp.waitForSelector('#capList a[data-ext="csv"]', { timeout: 10000 });
    await tp.click('#capList .linkish');
    await tp.waitForFunction(() => capUplot && capUplot.data[0].length > 0, null, { timeout: 10000 });
  });

  await check("target-rt: screenshot", async () => { await tp.waitForTimeout(500); await shot(tp, "live-target-rt.png"); });

  const pp = await ctx.newPage();
  watch(pp, "plant");
  await check("plant: page loads with its title and drive badges", async () => {
    const resp = await pp.goto(plantUrl, { waitUntil: "load" });
    assert(resp && resp.ok(), `GET / -> ${resp && resp.status()}`);
    assert((await pp.title()) === "plant-emulator", `title ${await pp.title()}`);
    await pp.waitForSelector("#drives .drive", { timeout: 20000 });
  });

  await check("plant: default panes (truth vs sensor, target-rt's estimate beside them, currents) draw data", async () => {
    const p = await plotsDraw(pp, 3);
    const all = p.flatMap((x) => x.sigs);
    for (const s of ["x.force_true_n", "x.force_sensor_n", "peer:x.f_est", "x.current_a", "y.current_a"]) assert(all.includes(s), `default view lacks ${s}: ${JSON.stringify(p)}`);
  });

  await check("plant: a capture is armed, plotted and downloaded", async () => {
    await armAndDownload(pp, false, "", 400);
  });

  await check("plant: a parameter batch through the form takes effect at a SYNC", async () => {
    await applyBatch(pp, plantUrl, { force_noise_std_n: 0.2, force_bias_n: 0.5 });
  });

  await check("plant: screenshot", async () => { await pp.waitForTimeout(500); await shot(pp, "live-plant-emulator.png"); });

  await check("a drive fault injected through the form turns the drive badges to fault; target-rt names the stop reason", async () => {
    await pp.click('#pgroups details[data-g="Fault injection"] summary');
    await pp.fill('#pgroups [data-name="fault_drive_node"][data-type]', "1");
    await pp.fill('#pgroups [data-name="fault_drive_emcy_code"][data-type]', String(0x2310));
    await pp.click("#papply");
    await pp.waitForFunction(() => /version \d+:/.test(document.getElementById("pmsg").textContent) && /fault_drive/.test(document.getElementById("pmsg").textContent), null, { timeout: 10000 });
    await pp.waitForFunction(() => {
      const d = document.querySelector('#drives .drive[data-node="1"]');
      return d && d.classList.contains("bad") && /fault/.test(d.textContent) && /0x2310/.test(d.textContent);
    }, null, { timeout: 10000 });
    await tp.bringToFront();
    await tp.waitForFunction(() => {
      const s = document.getElementById("stopReason");
      return !s.classList.contains("hidden") && /0x2310|fault/i.test(s.textContent);
    }, null, { timeout: 10000 });
    await tp.waitForFunction(() => /0x2310/.test((document.querySelector('#drives .drive[data-node="1"]') || {}).textContent || ""), null, { timeout: 10000 });
    await shot(tp, "live-target-rt-stopped.png");
    await shot(pp, "live-plant-emulator-fault.png");
  });

  await check("no script errors on the pages", async () => { assert(errors.length === 0, errors.join("; ")); });
  await check("no request outside the two processes; the peer only read (GET signals/stream)", async () => { assert(outside.length === 0, outside.join("; ")); });
} catch (e) {
  results.push(["browser launch", e]);
  console.log(`FAIL browser launch: ${e && e.message ? e.message : e}`);
} finally {
  if (ctx) await ctx.close();
  rmSync(profile, { recursive: true, force: true });
}
const failed = results.filter(([, e]) => e).length;
console.log(`${results.length - failed} passed, ${failed} failed`);
process.exit(failed ? 1 : 0);
