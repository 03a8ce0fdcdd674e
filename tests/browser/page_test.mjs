// Headless Chromium against a running target-rt: the page loads, the live plot updates,
// and a parameter submitted through the form takes effect (GET /params shows it).
// Usage: node page_test.mjs http://127.0.0.1:PORT/   (prints "N passed, M failed")
import { chromium } from "playwright-core";
import { mkdtempSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";

const base = process.argv[2] || "http://127.0.0.1:8701/";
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
async function getJson(path) {
  const r = await fetch(new URL(path, base));
  assert(r.ok, `${path}: HTTP ${r.status}`);
  return r.json();
}

const profile = mkdtempSync(join(tmpdir(), "rig-chromium-"));
let ctx;
try {
  ctx = await chromium.launchPersistentContext(profile, {
    executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
    headless: true,
    args: [
      "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
      "--disable-component-update", "--disable-sync", "--no-first-run",
    ],
  });
  const page = ctx.pages()[0] || (await ctx.newPage());
  const errors = [];
  page.on("pageerror", (e) => errors.push(String(e)));

  await check("page loads with the process title and parameter form", async () => {
    const resp = await page.goto(base, { waitUntil: "load" });
    assert(resp && resp.ok(), `GET / -> ${resp && resp.status()}`);
    assert((await page.title()) === "target-rt", `title ${await page.title()}`);
    await page.waitForSelector('#ptable [data-name="kv"]', { timeout: 10000 });
    await page.waitForSelector("#signals input", { timeout: 10000 });
  });

  await check("live plot updates from /stream", async () => {
    // Plot theta_ref and theta of X.
    await page.evaluate(() => {
      for (const c of document.querySelectorAll("#signals input")) {
        c.checked = c.value === "x.theta_ref" || c.value === "x.theta";
      }
    });
    await page.fill("#dec", "50");
    await page.click("#go");
    const cycleOf = async () => {
      const t = await page.textContent("#streamInfo");
      const m = /cycle (\d+)/.exec(t || "");
      return m ? Number(m[1]) : -1;
    };
    await page.waitForFunction(() => /cycle \d+/.test(document.getElementById("streamInfo").textContent), null, { timeout: 10000 });
    const c1 = await cycleOf();
    const img1 = await page.evaluate(() => document.getElementById("plot").toDataURL());
    await page.waitForTimeout(700);
    const c2 = await cycleOf();
    const img2 = await page.evaluate(() => document.getElementById("plot").toDataURL());
    assert(c2 > c1, `cycle counter did not advance (${c1} -> ${c2})`);
    assert(img1 !== img2, "canvas did not change");
    // Something was drawn: some pixels differ from the background.
    const inked = await page.evaluate(() => {
      const cv = document.getElementById("plot");
      const d = cv.getContext("2d").getImageData(0, 0, cv.width, cv.height).data;
      let n = 0;
      for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 0) n++;
      return n;
    });
    assert(inked > 500, `only ${inked} pixels drawn`);
  });

  await check("a parameter change through the form takes effect", async () => {
    const before = await getJson("params");
    const want = before.values.kv === 45 ? 46 : 45;
    await page.fill('#ptable [data-name="kv"]', String(want));
    await page.click('#pform button[type="submit"]');
    await page.waitForFunction(() => /version \d+: kv/.test(document.getElementById("pmsg").textContent), null, { timeout: 10000 });
    const msg = await page.textContent("#pmsg");
    assert(/at cycle \d+/.test(msg), `not applied at a cycle: ${msg}`);
    const after = await getJson("params");
    assert(after.values.kv === want, `GET /params kv = ${after.values.kv}, want ${want}`);
    assert(after.version === before.version + 1, `version ${before.version} -> ${after.version}`);
    const status = await getJson("status");
    assert(status.params_version === after.version, `status params_version ${status.params_version}`);
  });

  await check("an invalid value is refused with the reason and changes nothing", async () => {
    const before = await getJson("params");
    await page.waitForSelector('#ptable [data-name="torque_limit"]');
    await page.fill('#ptable [data-name="torque_limit"]', "-5");
    // The schema's bounds reach the form: the browser itself flags the value.
    const underflow = await page.evaluate(() =>
      document.querySelector('#ptable [data-name="torque_limit"]').validity.rangeUnderflow);
    assert(underflow, "the form accepted torque_limit = -5");
    // Bypass the browser's check: the server must refuse it and the page must say why.
    await page.evaluate(() =>
      document.getElementById("pform").dispatchEvent(new Event("submit", { cancelable: true })));
    await page.waitForFunction(() => document.getElementById("pmsg").className.includes("err"), null, { timeout: 10000 });
    const msg = await page.textContent("#pmsg");
    assert(msg.includes("422") && msg.includes("torque_limit"), msg);
    const after = await getJson("params");
    assert(after.version === before.version, "version changed");
  });

  await check("no script errors on the page", async () => {
    assert(errors.length === 0, errors.join("; "));
  });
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
