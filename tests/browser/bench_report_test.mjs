// Headless Chromium opens the bench report (target-rt test --report-dir DIR: DIR/report.html)
// from the file system: no script error, no console error, no request to anything but the
// file itself, every test's section and plot present. Saves a screenshot.
// Usage: node bench_report_test.mjs REPORT_HTML ARTIFACT_DIR [DOCS_IMG_DIR]
import { chromium } from "playwright-core";
import { mkdirSync, mkdtempSync, rmSync, copyFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { join, resolve } from "node:path";
import { pathToFileURL } from "node:url";

const report = resolve(process.argv[2]);
const artifacts = process.argv[3] || tmpdir();
const docsImg = process.argv[4] || "";
mkdirSync(artifacts, { recursive: true });
const url = pathToFileURL(report).href;
let passed = 0, failed = 0;
const check = (name, ok, why) => {
  if (ok) { passed++; console.log(`ok   ${name}`); } else { failed++; console.log(`FAIL ${name}: ${why}`); }
};
const profile = mkdtempSync(join(tmpdir(), "bench-report-"));
let ctx;
try {
  ctx = await chromium.launchPersistentContext(profile, {
    executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
    headless: true,
    viewport: { width: 1280, height: 1000 },
    args: ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"],
  });
  const page = await ctx.newPage();
  const errors = [];
  const outside = [];
  page.on("pageerror", (e) => errors.push(String(e)));
  page.on("console", (m) => { if (m.type() === "error") errors.push(`console: ${m.text()}`); });
  page.on("request", (r) => { if (r.url() !== url) outside.push(r.url()); });
  await page.goto(url, { waitUntil: "load" });
  const sections = await page.locator("h2").count();
  const plots = await page.locator("svg polyline").count();
  const verdicts = await page.locator("span.v").count();
  check("report loads without script or console errors", errors.length === 0, errors.join("; "));
  check("no request outside the file", outside.length === 0, outside.join(", "));
  check("a section per test", sections >= 1, `${sections} sections`);
  check("assessed signals plotted", plots >= sections, `${plots} polylines for ${sections} tests`);
  check("verdict badges", verdicts >= sections, `${verdicts}`);
  const shot = join(artifacts, "bench-report.png");
  await page.screenshot({ path: shot, fullPage: false });
  if (docsImg) copyFileSync(shot, join(docsImg, "bench-report.png"));
} catch (e) {
  check("browser", false, e && e.message ? e.message : e);
} finally {
  if (ctx) await ctx.close();
  rmSync(profile, { recursive: true, force: true });
}
console.log(`${passed} passed, ${failed} failed`);
process.exit(failed ? 1 : 0);
