// Static server for the check: www/, the studio-base bundle as /assets/, React 17
// UMD as /umd/, and the files of DATA_DIR (the layout and the MCAP) with HTTP
// range requests. Usage: node server.mjs PORT DATA_DIR
import http from "node:http";
import fs from "node:fs";
import path from "node:path";
const [port, dataDir] = [Number(process.argv[2]), process.argv[3]];
const types = { ".js": "text/javascript", ".html": "text/html", ".json": "application/json",
  ".wasm": "application/wasm", ".png": "image/png", ".ttf": "font/ttf", ".woff2": "font/woff2" };
function file(u) {
  if (u === "/umd/react.production.min.js") return "node_modules/react/umd/react.production.min.js";
  if (u === "/umd/react-dom.production.min.js") return "node_modules/react-dom/umd/react-dom.production.min.js";
  if (u.startsWith("/assets/")) return "node_modules/@foxglove/studio-base/assets/" + u.slice(8);
  if (u === "/" || u === "/index.html") return "www/index.html";
  if (u === "/host.js") return "www/host.js";
  return path.join(dataDir, path.basename(u));
}
http.createServer((req, res) => {
  const f = file(decodeURIComponent(new URL(req.url, "http://x").pathname));
  if (!fs.existsSync(f) || fs.statSync(f).isDirectory()) { res.writeHead(404); res.end(); return; }
  const size = fs.statSync(f).size;
  const h = { "Content-Type": types[path.extname(f)] || "application/octet-stream", "Accept-Ranges": "bytes" };
  const r = req.headers.range && /bytes=(\d+)-(\d*)/.exec(req.headers.range);
  if (r) {
    const s = Number(r[1]), e = r[2] ? Math.min(Number(r[2]), size - 1) : size - 1;
    res.writeHead(206, { ...h, "Content-Range": `bytes ${s}-${e}/${size}`, "Content-Length": e - s + 1 });
    fs.createReadStream(f, { start: s, end: e }).pipe(res);
  } else {
    res.writeHead(200, { ...h, "Content-Length": size });
    fs.createReadStream(f).pipe(res);
  }
}).listen(port, "127.0.0.1", () => console.log(`listening on ${port}`));
