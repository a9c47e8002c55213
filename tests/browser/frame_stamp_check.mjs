// Decodes the frame stamp of JPEG files in headless Chromium with the page's own decoder.
//
//   node frame_stamp_check.mjs <webxr page dir> <jpeg dir> <name.jpg> [...]
//
// Serves both folders under one made-up origin (playwright routes, no server), lets Chromium
// decode each JPEG (an <img>, drawn on a canvas), reads the RGBA pixels of the stamp's corner
// (as the operator page would from the image it shows) and runs decodeFrameStamp() from
// services/tracker_gateway/webxr/frame_stamp.js on them, at full size and drawn at half size
// (scale 0.5). Prints one JSON line: {"ok": true, "results": [{name, full, half}, ...]}.
import { readFile } from "node:fs/promises";
import path from "node:path";
import { chromium } from "playwright-core";

const [pageDir, jpegDir, ...names] = process.argv.slice(2);
if (!pageDir || !jpegDir || names.length === 0) {
  console.error("usage: node frame_stamp_check.mjs <webxr dir> <jpeg dir> <name.jpg>...");
  process.exit(2);
}
const ORIGIN = "http://frame-stamp.test";
const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  headless: true,
  args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync"],
});
let code = 0;
try {
  const page = await browser.newPage();
  page.on("pageerror", (e) => console.error(`[page error] ${e}`));
  await page.route(`${ORIGIN}/**`, async (route) => {
    const rel = new URL(route.request().url()).pathname.replace(/^\/+/, "");
    if (rel === "" || rel === "index.html") {
      return route.fulfill({ contentType: "text/html", body: "<!doctype html><body></body>" });
    }
    const [dir, type] = rel.endsWith(".js") ? [pageDir, "text/javascript"] : [jpegDir, "image/jpeg"];
    try {
      return route.fulfill({ contentType: type, body: await readFile(path.join(dir, path.basename(rel))) });
    } catch (e) {
      return route.fulfill({ status: 404, body: String(e) });
    }
  });
  await page.goto(`${ORIGIN}/index.html`);
  const results = await page.evaluate(async (names) => {
    const { decodeFrameStamp, FRAME_STAMP_LAYOUT: L } = await import("/frame_stamp.js");
    const out = [];
    for (const name of names) {
      const img = new Image();
      img.src = `/${name}`;
      await img.decode();
      const read = (scale) => {
        const w = Math.round(img.naturalWidth * scale), h = Math.round(img.naturalHeight * scale);
        const canvas = document.createElement("canvas");
        canvas.width = w;
        canvas.height = h;
        const ctx = canvas.getContext("2d", { willReadFrequently: true });
        ctx.drawImage(img, 0, 0, w, h);
        const rw = Math.ceil(L.cols * L.blockPx * scale), rh = Math.ceil(L.rows * L.blockPx * scale);
        const data = ctx.getImageData(0, 0, rw, rh).data; // only the stamp's corner
        return decodeFrameStamp(data, rw, rh, { scale });
      };
      out.push({ name, width: img.naturalWidth, height: img.naturalHeight, full: read(1), half: read(0.5) });
    }
    return out;
  }, names);
  process.stdout.write(JSON.stringify({ ok: true, results }) + "\n");
} catch (e) {
  process.stdout.write(JSON.stringify({ ok: false, error: String(e && e.stack ? e.stack : e) }) + "\n");
  code = 1;
} finally {
  await browser.close();
}
process.exit(code);
