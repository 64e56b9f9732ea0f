// Opens the layout and the MCAP in the host page in headless Chromium, seeks
// to TIME, waits, and checks that every panel shows data:
//   Map: Leaflet paths drawn (the route and the fixes);
//   Log: a pignav message listed;
//   3D and Plot: coloured pixels on the canvas, outside the panel's own HTML
//   (toolbar, legend swatches), which an empty panel does not have.
// Prints one line per panel and writes a screenshot; exits 1 if a panel is
// empty or the page threw.
// Usage: node check.mjs PORT LAYOUT.json RUN.mcap TIME SCREENSHOT.png
import puppeteer from "puppeteer-core";
import { PNG } from "pngjs";
const [port, layout, mcap, time, shotPath] = process.argv.slice(2);
const browser = await puppeteer.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  headless: "new",
  args: ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist", "--disable-background-networking", "--no-first-run"],
});
const page = await browser.newPage();
await page.setViewport({ width: 1800, height: 1100 });
const pageErrors = [];
page.on("pageerror", (e) => pageErrors.push(String(e)));
await page.goto(`http://127.0.0.1:${port}/?layout=${layout}&mcap=${mcap}&time=${time}`, { waitUntil: "load" });
// The panels subscribe, the data source reads the chunks they need, and the
// plots load their whole series: 25 s is well past what the 26 MB fixture takes.
await new Promise((r) => setTimeout(r, 25000));
const tiles = await page.$$eval(".mosaic-tile", (ts) => ts
  .filter((t) => !t.querySelector(".mosaic-tile"))
  .map((t) => {
    const r = t.getBoundingClientRect();
    const masks = [...t.querySelectorAll("*")]
      .filter((e) => e.tagName !== "CANVAS" && !e.querySelector("canvas"))
      .map((e) => e.getBoundingClientRect())
      .filter((m) => m.width * m.height < 0.5 * r.width * r.height)
      .map((m) => [m.x, m.y, m.x + m.width, m.y + m.height]);
    return { x: r.x, y: r.y, w: r.width, h: r.height, text: t.innerText,
      leafletPaths: t.querySelectorAll("path.leaflet-interactive").length,
      canvases: t.querySelectorAll("canvas").length, masks };
  }));
const shot = PNG.sync.read(await page.screenshot({ path: shotPath }));
await browser.close();
let failed = pageErrors.length > 0;
for (const e of pageErrors) console.log(`page error: ${e}`);
for (const t of tiles) {
  const title = t.text.split("\n")[0].trim();
  if (title === "Data source") continue;
  let colored = 0, total = 0;
  for (let y = Math.round(t.y + 30); y < t.y + t.h - 2; y += 2) {
    for (let x = Math.round(t.x + 2); x < t.x + t.w - 2; x += 2) {
      if (t.masks.some(([x0, y0, x1, y1]) => x >= x0 && x <= x1 && y >= y0 && y <= y1)) continue;
      const i = (y * shot.width + x) * 4;
      const [r, g, b] = [shot.data[i], shot.data[i + 1], shot.data[i + 2]];
      total++;
      if (Math.max(r, g, b) - Math.min(r, g, b) > 60) colored++;
    }
  }
  const frac = total ? colored / total : 0;
  let kind, ok, what;
  if (title === "map") {
    kind = "Map"; ok = t.leafletPaths > 0; what = `${t.leafletPaths} paths`;
  } else if (t.text.includes("DEBUG")) {
    kind = "Log"; ok = t.text.includes("[pignav]");
    what = ok ? `"${t.text.split("\n").find((l) => l.includes("[pignav]")).slice(0, 70)}..."` : "no pignav message";
  } else {
    kind = t.canvases ? (title === "3D" ? "3D" : "Plot") : "?"; ok = frac >= 0.001;
    what = `${(100 * frac).toFixed(2)} % coloured pixels`;
  }
  failed ||= !ok;
  console.log(`${ok ? "data " : "EMPTY"}  ${kind.padEnd(4)} ${title.padEnd(60)} ${what}`);
}
process.exit(failed ? 1 : 0);
