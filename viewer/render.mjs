// Render a .glb with the viewer in headless Chromium (software WebGL) and save the frame.
// usage: node render.mjs FILE.glb OUT.png [--width W] [--height H] [--chromium PATH]
//        [--query "sh=1&force=x,y,z"]   (more of the page's parameters, see viewer.js)
// Prints one JSON line: {"png", "stats"}. Exit code 2 when Chromium cannot start.
import { createServer } from 'node:http';
import { readFile, writeFile } from 'node:fs/promises';
import { extname, join, resolve, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const here = dirname(fileURLToPath(import.meta.url));
const args = process.argv.slice(2);
const opt = (name, dflt) => {
  const i = args.indexOf(name);
  return i >= 0 ? args[i + 1] : dflt;
};
const [glbPath, outPath] = args;
const width = parseInt(opt('--width', '512'), 10);
const height = parseInt(opt('--height', '512'), 10);
const executablePath = opt('--chromium', process.env.CHROMIUM || '/usr/bin/chromium');
const query = opt('--query', '');
const TYPES = { '.html': 'text/html', '.js': 'text/javascript', '.mjs': 'text/javascript',
                '.glb': 'model/gltf-binary', '.json': 'application/json' };

// the viewer's folder, and the one .glb under /scene.glb; nothing else
const server = createServer(async (req, res) => {
  const url = new URL(req.url, 'http://localhost');
  const file = url.pathname === '/scene.glb' ? resolve(glbPath)
    : join(here, decodeURIComponent(url.pathname));
  if (url.pathname !== '/scene.glb' && !file.startsWith(here)) {
    res.writeHead(403); res.end(); return;
  }
  try {
    const body = await readFile(file);
    res.writeHead(200, { 'Content-Type': TYPES[extname(file)] || 'application/octet-stream' });
    res.end(body);
  } catch {
    res.writeHead(404); res.end();
  }
});
await new Promise((ok) => server.listen(0, '127.0.0.1', ok));
const port = server.address().port;

let browser;
try {
  browser = await chromium.launch({
    executablePath, headless: true,
    args: ['--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist',
           '--no-sandbox'],
  });
} catch (e) {
  process.stderr.write(`chromium cannot start: ${String(e.message || e).split('\n')[0]}\n`);
  server.close();
  process.exit(2);
}
try {
  const page = await browser.newPage({ viewport: { width, height } });
  const logs = [];
  page.on('console', (m) => logs.push(m.text()));
  page.on('pageerror', (e) => logs.push(String(e)));
  await page.goto(`http://127.0.0.1:${port}/index.html?glb=/scene.glb&w=${width}&h=${height}`
                  + (query ? `&${query}` : ''));
  await page.waitForFunction(() => window.viewerDone || window.viewerError, null,
                             { timeout: 120000 });
  const error = await page.evaluate(() => window.viewerError);
  if (error) throw new Error(`viewer: ${error}\n${logs.join('\n')}`);
  const url = await page.evaluate(() => document.querySelector('canvas').toDataURL('image/png'));
  await writeFile(outPath, Buffer.from(url.split(',')[1], 'base64'));
  const stats = await page.evaluate(() => window.viewerStats);
  process.stdout.write(JSON.stringify({ png: outPath, stats }) + '\n');
} finally {
  await browser.close();
  server.close();
}
