// Drives headless Chromium (Debian's `chromium`, through playwright-core)
// against `aic up`, as a person would: the web page, its run form, the run
// reaching `finished`, then the Rerun web viewer the service hosts, on that
// finished run and on a run still going (live). tests/e2e/browser.rs runs it.
//
// usage: node browser.js http://HOST:PORT OUT_DIR
// Prints one JSON object of what it saw on its last line; exits non-zero,
// saying why, on the first check that fails. Screenshots go to OUT_DIR.

"use strict";
const fs = require("fs");
const path = require("path");
const zlib = require("zlib");
const { chromium } = require("playwright-core");

const [base, outDir] = process.argv.slice(2);
if (!base || !outDir) {
  console.error("usage: node browser.js http://HOST:PORT OUT_DIR");
  process.exit(2);
}
// The prebuilt viewer asks two outside services for fonts and telemetry;
// they are answered empty here, offline or not.
const OUTSIDE = /fonts\.googleapis\.com|fonts\.gstatic\.com|tel\.rerun\.io/;

function fail(why) {
  throw new Error(why);
}

async function api(pathName, init) {
  const res = await fetch(base + pathName, init);
  const text = await res.text();
  let body;
  try {
    body = JSON.parse(text);
  } catch {
    body = text;
  }
  return { status: res.status, body };
}

async function until(what, ms, probe) {
  const end = Date.now() + ms;
  for (;;) {
    const v = await probe();
    if (v) return v;
    if (Date.now() > end) fail(`timed out after ${ms / 1000} s waiting for ${what}`);
    await new Promise((r) => setTimeout(r, 1000));
  }
}

// A PNG screenshot (8-bit RGBA or RGB, non-interlaced, as Chromium writes
// them) decoded to its pixels, to see what the WebGL canvas drew.
function decodePng(buf) {
  let pos = 8;
  let width = 0, height = 0, channels = 0;
  const idat = [];
  while (pos < buf.length) {
    const len = buf.readUInt32BE(pos);
    const type = buf.toString("ascii", pos + 4, pos + 8);
    const data = buf.subarray(pos + 8, pos + 8 + len);
    if (type === "IHDR") {
      width = data.readUInt32BE(0);
      height = data.readUInt32BE(4);
      if (data[8] !== 8 || data[12] !== 0) fail("unexpected PNG format");
      channels = { 2: 3, 6: 4 }[data[9]] || fail(`PNG colour type ${data[9]}`);
    } else if (type === "IDAT") {
      idat.push(data);
    }
    pos += 12 + len;
  }
  const raw = zlib.inflateSync(Buffer.concat(idat));
  const stride = width * channels;
  const px = Buffer.alloc(height * stride);
  for (let y = 0; y < height; y++) {
    const filter = raw[y * (stride + 1)];
    const line = raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1));
    for (let x = 0; x < stride; x++) {
      const a = x >= channels ? px[y * stride + x - channels] : 0;
      const b = y > 0 ? px[(y - 1) * stride + x] : 0;
      const c = x >= channels && y > 0 ? px[(y - 1) * stride + x - channels] : 0;
      let p;
      switch (filter) {
        case 0: p = 0; break;
        case 1: p = a; break;
        case 2: p = b; break;
        case 3: p = (a + b) >> 1; break;
        case 4: {
          const q = a + b - c, pa = Math.abs(q - a), pb = Math.abs(q - b), pc = Math.abs(q - c);
          p = pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
          break;
        }
        default: fail(`PNG filter ${filter}`);
      }
      px[y * stride + x] = (line[x] + p) & 0xff;
    }
  }
  return { width, height, channels, px };
}

// How much of the picture is not its most common colour, and how many
// colours it has: a viewer that drew plots has many of both, an empty or
// crashed one almost none.
function pixelStats(png) {
  const { width, height, channels, px } = decodePng(png);
  const counts = new Map();
  for (let i = 0; i < width * height; i++) {
    const o = i * channels;
    const key = (px[o] << 16) | (px[o + 1] << 8) | px[o + 2];
    counts.set(key, (counts.get(key) || 0) + 1);
  }
  const background = Math.max(...counts.values());
  return {
    width,
    height,
    colours: counts.size,
    non_background: 1 - background / (width * height),
  };
}

// Opens the viewer at `viewUrl` in a fresh page and follows what it loads;
// waits up to `canvasMs` for the viewer to show its canvas.
async function openViewer(browser, viewUrl, rrdPath, canvasMs) {
  const page = await browser.newPage({ viewport: { width: 1600, height: 1000 } });
  const seen = { console_errors: [], outside_requests: [], rrd: null, page_errors: [] };
  // Answered here, empty, so that an error left is the service's or the viewer's.
  await page.route((url) => OUTSIDE.test(url.href), (route) => {
    seen.outside_requests.push(route.request().url());
    return route.fulfill({ status: 204, body: "" });
  });
  page.on("console", (m) => {
    if (m.type() !== "error") return;
    seen.console_errors.push(m.text());
  });
  page.on("pageerror", (e) => seen.page_errors.push(String(e)));
  page.on("requestfailed", (r) => {
    const why = `request failed: ${r.url()}: ${r.failure() && r.failure().errorText} ` +
      `(${seen.rrd_received} bytes in, ${seen.rrd ? (Date.now() - seen.rrd.started_ms) / 1000 : "?"} s after the answer)`;
    if (!r.url().endsWith(rrdPath)) return seen.console_errors.push(why);
    seen.rrd_failed = { why, error: r.failure() && r.failure().errorText, received: seen.rrd_received };
  });
  page.on("response", (r) => {
    if (r.url().endsWith(rrdPath)) seen.rrd = { status: r.status(), started_ms: Date.now() };
  });
  page.on("requestfinished", async (r) => {
    if (!r.url().endsWith(rrdPath)) return;
    const at_ms = Date.now();
    // The decoded body: a live stream is chunked, and the chunks' framing is
    // not the recording's.
    const response = await r.response().catch(() => null);
    const body = response ? await response.body().catch(() => null) : null;
    // Chromium keeps at most 10 MB of one response for `body()`: a longer
    // live recording is counted from the chunks the network domain reported
    // (their decoded lengths), all in by the time the request finished.
    seen.rrd_finished = { bytes: body ? body.length : seen.rrd_received, at_ms, counted: !body };
  });
  // What reached the browser of the recording, chunk by chunk, to tell a
  // stream the service did not end from one the viewer did not finish reading.
  const cdp = await page.context().newCDPSession(page);
  await cdp.send("Network.enable");
  let rrdRequestId = null;
  seen.rrd_received = 0;
  cdp.on("Network.requestWillBeSent", (e) => {
    if (e.request.url.endsWith(rrdPath)) rrdRequestId = e.requestId;
  });
  cdp.on("Network.dataReceived", (e) => {
    if (e.requestId === rrdRequestId) seen.rrd_received += e.dataLength;
  });
  const response = await page.goto(viewUrl);
  if (!response.url().includes("/viewer/?url=")) fail(`the view link went to ${response.url()}`);
  await page.waitForSelector("canvas", { timeout: canvasMs });
  return { page, seen };
}

// How the viewer's read of the recording ended, once it has: the body read
// to its end, or a hang-up right after the last byte (the viewer stops
// reading at the recording's end-of-stream message, which can come before
// the HTTP body's own end). Any other failure fails the test.
function recordingRead(seen, fileBytes) {
  const failed = seen.rrd_failed;
  if (failed && failed.error === "net::ERR_ABORTED" && failed.received === fileBytes)
    return { bytes: failed.received, hung_up_at_end: true };
  if (failed) fail(failed.why);
  return seen.rrd_finished;
}

async function main() {
  fs.mkdirSync(outDir, { recursive: true });
  const browser = await chromium.launch({
    executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
    args: [
      "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
      "--ignore-gpu-blocklist", "--disable-quic", "--no-first-run",
      "--disable-background-networking", "--disable-component-update", "--disable-sync",
    ],
  });
  const report = {};
  try {
    // 1. The page: forms, and the live part listing the embedded plant.
    const page = await browser.newPage({ viewport: { width: 1400, height: 1100 } });
    await page.goto(base + "/");
    await page.waitForSelector("form#start-run");
    const live = page.frameLocator("iframe#live");
    await until("the plant in the page's live part", 30000, async () =>
      (await live.locator("body").innerText().catch(() => "")).includes("plant-"));

    // 2. A SIMO run from the form.
    await page.selectOption("form#start-run select[name=scenario]", "simo");
    await page.fill("form#start-run input[name=gamma_s]", "0.8");
    await page.fill("form#start-run input[name=gamma_c]", "0.7");
    await page.fill("form#start-run input[name=seed]", "4");
    await page.selectOption("form#start-run select[name=mode]", "lockstep");
    await page.fill("form#start-run input[name=duration]", "8");
    await Promise.all([page.waitForNavigation(), page.click("form#start-run button[type=submit]")]);
    if (new URL(page.url()).pathname !== "/") fail(`the form went to ${page.url()}`);
    const errorBox = await page.locator(".error").count();
    if (errorBox) fail(`the page shows an error: ${await page.locator(".error").innerText()}`);

    // 3. It reaches `finished` on the page, with its metrics.
    const runs = (await api("/runs")).body.runs;
    if (!runs.length) fail("GET /runs lists no run after the form");
    const runId = runs[0].id;
    const row = live.locator(`tr[data-run="${runId}"]`);
    await until(`run ${runId} finished on the page`, 180000, async () =>
      (await row.innerText().catch(() => "")).includes("finished"));
    const rowText = await row.innerText();
    if (!/PCTE NRMSE \d/.test(rowText)) fail(`no metrics in the run's row: ${rowText}`);
    const view = (await api(`/runs/${runId}`)).body;
    if (view.state !== "finished") fail(`GET /runs/${runId}: ${JSON.stringify(view)}`);
    if (view.spec.scenario !== "simo" || view.spec.gamma_s !== 0.8 || view.spec.seed !== 4)
      fail(`the run's spec is not what the form said: ${JSON.stringify(view.spec)}`);
    await page.screenshot({ path: path.join(outDir, "page.png"), fullPage: true });
    report.page = { run: runId, row: rowText.replace(/\s+/g, " ").trim() };

    // 4. The viewer on the finished run, from the page's own link.
    const href = await row.locator("a", { hasText: "view" }).getAttribute("href");
    const rrdPath = `/runs/${runId}/recording.rrd`;
    const done = await openViewer(browser, base + href, rrdPath, 60000);
    const fileBytes = Number((await fetch(base + rrdPath, { method: "HEAD" })).headers.get("content-length"));
    const read = await until("the viewer to download the finished recording", 60000, async () =>
      recordingRead(done.seen, fileBytes));
    if (done.seen.rrd.status !== 200) fail(`the recording answered ${done.seen.rrd.status}`);
    if (read.bytes !== fileBytes) fail(`the viewer got ${read.bytes} of ${fileBytes} bytes`);
    await done.page.waitForTimeout(15000);
    const finishedShot = await done.page.screenshot({ path: path.join(outDir, "viewer.png") });
    report.finished_view = { ...done.seen, bytes: fileBytes, read, pixels: pixelStats(finishedShot) };

    // The same viewer with nothing loaded, as the measure of "drew nothing".
    const empty = await browser.newPage({ viewport: { width: 1600, height: 1000 } });
    await empty.goto(base + "/viewer/?persist=0&hide_welcome_screen");
    // Attached, not visible: with nothing to show, the viewer may keep its
    // canvas hidden (Debian's Chromium 156.0.8078.149 does), and a hidden
    // canvas is as much "nothing drawn" as an empty one.
    await empty.waitForSelector("canvas", { state: "attached", timeout: 60000 });
    await empty.waitForTimeout(10000);
    report.empty_view = { pixels: pixelStats(await empty.screenshot()) };
    await empty.close();

    // 5. Live: a real-time run, viewed while it runs, then stopped from the
    // page. It is long enough to outlast a slow viewer start on a busy
    // machine (the viewer's canvas took over 40 s to show in CI once), and
    // the stop button ends it rather than the clock.
    const started = await api("/runs", {
      method: "POST",
      headers: { "content-type": "application/json" },
      body: JSON.stringify({ scenario: "simo", gamma_s: 0.8, gamma_c: 0.7, seed: 5, mode: "realtime", duration: 600 }),
    });
    if (started.status !== 201) fail(`POST /runs: ${started.status} ${JSON.stringify(started.body)}`);
    const liveId = started.body.id;
    const liveRrd = `/runs/${liveId}/recording.rrd`;
    // On a loaded machine the live viewer has kept its canvas hidden for
    // over 60 s (a cold CI build); the run's 600 s leave room for 300.
    const watching = await openViewer(browser, base + started.body.links.view, liveRrd, 300000);
    await until("the live recording to start streaming", 60000, async () => watching.seen.rrd);
    await watching.page.waitForTimeout(15000);
    const during = (await api(`/runs/${liveId}`)).body;
    const liveShot = await watching.page.screenshot({ path: path.join(outDir, "viewer-live.png") });
    report.live_view = {
      run: liveId,
      state_at_screenshot: during.state,
      steps_at_screenshot: during.steps,
      total_steps: during.total_steps,
      pixels: pixelStats(liveShot),
    };
    if (during.state !== "running") fail(`the live run was ${during.state} at the screenshot`);
    // The page's stop button in the run's row. The live part reloads every
    // 2 s, so a click that lands as the frame reloads is made again.
    const liveRow = live.locator(`tr[data-run="${liveId}"]`);
    const stopped = await until(`run ${liveId} stopped from the page`, 60000, async () => {
      const view = (await api(`/runs/${liveId}`)).body;
      if (view.state !== "running") return view;
      await liveRow.locator("button", { hasText: "stop" }).click({ timeout: 5000 }).catch(() => null);
      return null;
    });
    const liveEndedAt = Date.now();
    if (stopped.state !== "stopped") fail(`the stop button left the live run ${stopped.state}`);
    report.live_view.state_after_stop = stopped.state;
    report.live_view.steps_at_stop = stopped.steps;
    // The viewer decodes as it reads: on a busy machine the tail takes a while.
    const liveBytes = Number((await fetch(base + liveRrd, { method: "HEAD" })).headers.get("content-length"));
    const streamed = await until(`the live stream to end (${liveBytes} bytes written)`, 180000, async () => {
      const read = recordingRead(watching.seen, liveBytes);
      if (!read) console.error(`live stream: ${watching.seen.rrd_received} bytes received`);
      return read;
    });
    report.live_view.stream_bytes = streamed.bytes;
    report.live_view.viewer_hung_up_at_end = Boolean(streamed.hung_up_at_end);
    report.live_view.file_bytes = liveBytes;
    report.live_view.console_errors = watching.seen.console_errors;
    report.live_view.page_errors = watching.seen.page_errors;
    report.live_view.outside_requests = watching.seen.outside_requests;
    if (streamed.bytes !== liveBytes)
      fail(`the live stream gave ${streamed.bytes} of the recording's ${liveBytes} bytes`);
    // Answered while the run went on, and read to its end after it ended.
    if (!(watching.seen.rrd.started_ms < liveEndedAt - 5000))
      fail("the live stream did not stay open while the run went on");

    // 6. A run that does not exist: an HTML 404 page.
    const missing = await browser.newPage();
    const res404 = await missing.goto(base + "/runs/no-such-run/view");
    report.missing = { status: res404.status(), title: await missing.title() };
    if (res404.status() !== 404) fail(`/runs/no-such-run/view answered ${res404.status()}`);

    const blank = report.empty_view.pixels;
    for (const [name, v] of [["finished_view", report.finished_view], ["live_view", report.live_view]]) {
      // Plots of thousands of samples: far more drawn, in far more colours
      // (antialiased lines), than the same viewer with nothing loaded.
      if (!(v.pixels.non_background > 2 * blank.non_background && v.pixels.colours > 3 * blank.colours))
        fail(`${name}: the viewer drew no more than an empty one: ${JSON.stringify(v.pixels)} vs ${JSON.stringify(blank)}`);
      if (v.console_errors.length || v.page_errors.length)
        fail(`${name}: errors in the viewer: ${JSON.stringify([...v.console_errors, ...v.page_errors])}`);
    }
  } finally {
    await browser.close();
  }
  console.log(JSON.stringify(report));
}

main().catch((e) => {
  console.error(String(e && e.stack ? e.stack : e));
  process.exit(1);
});
