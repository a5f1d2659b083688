// Headless-Chromium trial of one curvelab notebook in a running JupyterLab, as a new user would:
// open the notebook, Run > Run All Cells, wait for the trame 3D view (an iframe) to render,
// screenshot, move the notebook's ipywidgets slider with the keyboard, screenshot again, and
// check that the 3D view's pixels changed.
//
//   node tools/browser_trial.mjs --url http://127.0.0.1:PORT --notebook 04_layers.ipynb --out out/browser
//
// Started by tools/browser_trial.sh, which starts and stops JupyterLab. Only 127.0.0.1 /
// localhost is reached: every other request is aborted and logged. Every wait is bounded.
// Exit status: 0 all checks passed, 1 a check failed, 2 bad usage / set-up.

import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const here = path.dirname(fileURLToPath(import.meta.url));
const pw = path.join(here, 'browser', 'node_modules', 'playwright-core', 'index.mjs');
if (!fs.existsSync(pw)) {
  console.error(`browser_trial: ${pw} missing: run tools/browser_trial.sh (it npm-installs playwright-core)`);
  process.exit(2);
}
const { chromium } = await import(pw);

function arg(name, fallback) {
  const i = process.argv.indexOf(`--${name}`);
  return i > 0 && i + 1 < process.argv.length ? process.argv[i + 1] : fallback;
}
const base = arg('url');
const notebook = arg('notebook', '04_layers.ipynb');
const outDir = path.resolve(arg('out', 'out/browser'));
const chromiumPath = arg('chromium', '/usr/bin/chromium');
const runTimeout = Number(arg('run-timeout', '240')) * 1000; // all cells
const viewTimeout = Number(arg('view-timeout', '90')) * 1000; // trame view painted
const presses = Number(arg('presses', '5'));
// share of the view's pixels (channel delta > 24) that count as "changed" / "still": the base
// points of 01_mesh_and_base change ~0.1 % of the view, a new layer in 04_layers ~8 %
const CHANGED = 0.0003;
const STILL = 0.0001;
if (!base || !/^http:\/\/(127\.0\.0\.1|localhost):\d+$/.test(base)) {
  console.error('browser_trial: --url http://127.0.0.1:PORT is required (loopback only)');
  process.exit(2);
}
if (!fs.existsSync(chromiumPath)) {
  console.error(`browser_trial: ${chromiumPath} not found: apt-get install -y chromium`);
  process.exit(2);
}
fs.mkdirSync(outDir, { recursive: true });
const stem = path.basename(notebook, '.ipynb');
const shot = (name) => path.join(outDir, `${stem}_${name}.png`);
const logLines = [];
const log = (...a) => {
  const line = `[${new Date().toISOString().slice(11, 19)}] ${a.join(' ')}`;
  logLines.push(line);
  console.log(line);
};
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const checks = [];
const check = (name, ok, detail = '') => {
  checks.push({ name, ok: Boolean(ok), detail });
  log(ok ? 'PASS' : 'FAIL', name, detail);
};

const userDir = fs.mkdtempSync(path.join(os.tmpdir(), 'curvelab-chromium-'));
const args = [
  '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
  '--disable-background-networking', '--disable-component-update', '--disable-sync',
  // WebGL through SwiftShader (software), for the client-side (vtk.js) half of the trame view
  '--use-angle=swiftshader', '--enable-unsafe-swiftshader',
];
const context = await chromium.launchPersistentContext(userDir, {
  executablePath: chromiumPath, headless: true, args, timeout: 60000,
  viewport: { width: 1400, height: 1700 }, deviceScaleFactor: 1,
});
const watchdogMs = runTimeout + 240000;
const watchdog = setTimeout(() => {
  log(`FAIL watchdog: trial ran past ${watchdogMs / 60000} min`);
  writeResult(1);
  process.exit(1);
}, watchdogMs);
// what the notebook should show: a 3D view if a cell calls .show(), a slider if one returns controls
const nbJson = JSON.parse(fs.readFileSync(path.join(here, '..', 'notebooks', notebook), 'utf8'));
const nbSource = nbJson.cells.filter((c) => c.cell_type === 'code')
  .map((c) => (Array.isArray(c.source) ? c.source.join('') : c.source)).join('\n');
const wantsView = /\.show\(\)/.test(nbSource);
const wantsSlider = /\bcontrols\b|_slider\(/.test(nbSource);
// console errors; the trame client's launcher probe (below) is counted apart
const consoleErrors = [];
let launcherProbe = 0;
const summary = { cells: '', view: wantsView ? 'not painted' : 'none (no 3D cell)', slider: wantsSlider ? 'not moved' : 'none (no slider)', redraw: '' };
let status = 1;
try {
  await context.route('**/*', (route) => {
    const u = new URL(route.request().url());
    if (['http:', 'ws:'].includes(u.protocol) && !['127.0.0.1', 'localhost'].includes(u.hostname)) {
      log('blocked (not loopback):', u.href);
      return route.abort();
    }
    return route.continue();
  });
  const page = context.pages()[0] || (await context.newPage());
  page.on('console', (m) => {
    if (!['error', 'warning'].includes(m.type())) return;
    log(`console.${m.type()}:`, m.text().slice(0, 300));
    // Chromium's own line for the 405 of the launcher probe: counted with the probe
    if (m.type() === 'error' && !/status of 405/.test(m.text())) consoleErrors.push(m.text().slice(0, 200));
  });
  page.on('pageerror', (e) => { log('pageerror:', String(e).slice(0, 300)); consoleErrors.push(String(e).slice(0, 200)); });
  page.on('requestfailed', (r) => log('requestfailed:', r.url().slice(0, 200), r.failure()?.errorText ?? ''));
  page.on('dialog', (d) => d.dismiss());
  page.on('response', (r) => {
    if (r.status() < 400) return;
    log(`HTTP ${r.status()}:`, r.request().method(), r.url().slice(0, 200));
    // trame-client with no sessionURL first POSTs to <base>/paraview/ (the ParaViewWeb
    // launcher protocol); trame's aiohttp server has no launcher and answers 405, and the client
    // then connects to ws://<host>/ws. Harmless: counted apart from the console errors.
    if (r.status() === 405 && r.request().method() === 'POST' && /\/paraview\/$/.test(r.url())) launcherProbe += 1;
    else consoleErrors.push(`HTTP ${r.status()} ${r.request().method()} ${r.url().slice(0, 120)}`);
  });

  const gl = await page.evaluate(() => {
    const c = document.createElement('canvas');
    const g = c.getContext('webgl2') || c.getContext('webgl');
    if (!g) return null;
    const d = g.getExtension('WEBGL_debug_renderer_info');
    return d ? g.getParameter(d.UNMASKED_RENDERER_WEBGL) : g.getParameter(g.RENDERER);
  });
  check('WebGL available in headless Chromium', gl, gl ?? 'no WebGL context');

  // ?reset: a fresh workspace, so the notebooks of earlier trials in this JupyterLab are not
  // reopened beside this one (their cells would count as this notebook's)
  const url = `${base}/lab/tree/${notebook}?reset`;
  log('open', url);
  await page.goto(url, { waitUntil: 'domcontentloaded', timeout: 60000 });
  await page.locator('.jp-NotebookPanel .jp-Cell').first().waitFor({ timeout: 90000 });
  // JupyterLab asks a new user which kernel to start ("Select Kernel"): accept the default
  const acceptDialog = async () => {
    const dlg = page.locator('.jp-Dialog');
    if (await dlg.isVisible().catch(() => false)) {
      log('dialog:', (await dlg.innerText()).replace(/\s+/g, ' ').slice(0, 200));
      await page.locator('.jp-Dialog .jp-mod-accept').click().catch(() => {});
      return true;
    }
    return false;
  };
  for (let i = 0; i < 20 && !(await acceptDialog()); i += 1) await sleep(500);
  // and whether it wants Jupyter news: no
  await page.getByRole('button', { name: 'No', exact: true }).click({ timeout: 3000 }).catch(() => {});
  await page.waitForFunction(() => /Idle/.test(document.querySelector('.jp-StatusBar-Widget, #jp-main-statusbar')?.textContent || ''),
    null, { timeout: 90000 }).catch(() => log('kernel "Idle" not seen in the status bar in 90 s; running anyway'));
  await page.screenshot({ path: shot('0_opened') });

  // Run > Run All Cells (the menu a new user reaches for)
  await page.locator('#jp-MainMenu').getByText('Run', { exact: true }).click();
  await page.getByRole('menuitem', { name: /^Run All Cells/ }).click();
  const t0 = Date.now();
  log('Run All Cells clicked');
  const nCode = nbJson.cells.filter((c) => c.cell_type === 'code').length;
  // done when every code cell's prompt shows [n]: (not [*]: nor [ ]:)
  const tr = Date.now();
  let done = false;
  let said = Date.now();
  while (!done && Date.now() - tr < runTimeout) {
    await acceptDialog();
    const st = await page.evaluate(() => {
      const ps = [...document.querySelectorAll('.jp-NotebookPanel .jp-CodeCell .jp-InputPrompt')];
      return { n: ps.length, ran: ps.filter((p) => /\[\d+\]/.test(p.textContent)).length };
    });
    done = st.n === nCode && st.ran === nCode;
    // Run All stops at a cell that raises: nothing more will run
    if (!done && (await page.locator('.jp-RenderedText[data-mime-type="application/vnd.jupyter.error"]').count())) {
      log(`a cell raised: ${st.ran} of ${nCode} cells ran`);
      break;
    }
    if (!done && Date.now() - said > 30000) {
      log(`running: ${st.ran} of ${st.n} cell prompts show a number (the notebook has ${nCode})`);
      said = Date.now();
    }
    if (!done) await sleep(1000);
  }
  const nRan = await page.evaluate(() => [...document.querySelectorAll('.jp-NotebookPanel .jp-CodeCell .jp-InputPrompt')]
    .filter((p) => /\[\d+\]/.test(p.textContent)).length);
  summary.cells = `${nRan}/${nCode} cells ran (${((Date.now() - t0) / 1000).toFixed(0)} s)`;
  check('all code cells ran', done, done ? `${nCode} cells in ${((Date.now() - t0) / 1000).toFixed(1)} s`
    : `${nRan} of ${nCode} cells finished in ${runTimeout / 1000} s`);
  const errors = await page.locator('.jp-OutputArea-output[data-mime-type="application/vnd.jupyter.stderr"], .jp-RenderedText[data-mime-type="application/vnd.jupyter.error"]').allInnerTexts();
  const tracebacks = errors.filter((e) => /Error|Traceback/.test(e));
  check('no traceback in the outputs', tracebacks.length === 0, tracebacks.map((e) => e.slice(0, 400)).join(' | '));
  const stderr = errors.filter((e) => !/Error|Traceback/.test(e));
  if (stderr.length) log('stderr outputs:', stderr.map((e) => e.replace(/\s+/g, ' ').slice(0, 300)).join(' | '));

  // the trame view: an iframe whose src is the trame server's index.html; with several, the
  // first one after the slider (the view the slider redraws)
  const hasFrame = await page.locator('iframe.pyvista').first().waitFor({ timeout: wantsView ? 30000 : 3000 }).then(() => true, () => false);
  if (!hasFrame && !wantsView) {
    await page.screenshot({ path: shot('1_page'), fullPage: false });
    check('no 3D view expected (no .show() cell)', true);
    throw new Error('no 3D view in this notebook: nothing more to check');
  }
  const nFrames = await page.locator('iframe.pyvista').count();
  const frameIndex = await page.evaluate(() => {
    const slider = document.querySelector('.jp-OutputArea-output .widget-slider');
    const frames = [...document.querySelectorAll('iframe.pyvista')];
    if (!slider) return 0;
    const i = frames.findIndex((f) => slider.compareDocumentPosition(f) & Node.DOCUMENT_POSITION_FOLLOWING);
    return i < 0 ? frames.length - 1 : i;
  });
  const iframe = page.locator('iframe.pyvista').nth(Math.max(frameIndex, 0));
  if (nFrames > 1) log(`${nFrames} trame views; watching number ${frameIndex + 1}, the first after the slider`);
  const backendNote = await page.locator('.jp-OutputArea-output img').count();
  check('trame iframe present in the outputs', hasFrame,
    hasFrame ? await iframe.getAttribute('src') : `no iframe.pyvista; ${backendNote} static <img> outputs instead (static backend?)`);
  if (!hasFrame) {
    await page.screenshot({ path: shot('1_no_trame_view'), fullPage: false });
    throw new Error('no trame view');
  }
  const src = await iframe.getAttribute('src');
  check('iframe served from loopback', /^http:\/\/(localhost|127\.0\.0\.1):\d+\//.test(src ?? ''), src);
  await iframe.scrollIntoViewIfNeeded();
  const frame = await (await iframe.elementHandle()).contentFrame();
  // painted = the trame page has a remote-view <img> or a vtk.js <canvas> with a non-blank picture
  const painted = async () => {
    const buf = await iframe.screenshot();
    return { buf, stats: await imageStats(page, buf) };
  };
  let first = null;
  const tv = Date.now();
  while (Date.now() - tv < viewTimeout) {
    const ready = await frame.locator('canvas, img').count().catch(() => 0);
    if (ready) {
      first = await painted();
      if (isPainted(first.stats)) break; // more than a blank, grey or black panel
    }
    await sleep(2000);
  }
  if (first && isPainted(first.stats)) summary.view = 'view painted';
  check('trame 3D view painted', first && isPainted(first.stats),
    first ? `${describe(first.stats)}, in ${((Date.now() - tv) / 1000).toFixed(1)} s` : 'no canvas/img in the iframe');
  await sleep(3000); // let a server image update / client switch settle
  first = await painted();
  fs.writeFileSync(shot('2_view_before'), first.buf);
  if (!wantsSlider && (await page.locator('.jp-OutputArea-output .widget-slider').count()) === 0) {
    check('no slider expected (no controls in the notebook)', true);
    throw new Error('no slider in this notebook: nothing more to check');
  }
  const sliderCell = page.locator('.jp-OutputArea-output .widget-slider').first();
  await sliderCell.scrollIntoViewIfNeeded().catch(() => {});
  await page.screenshot({ path: shot('1_page_before') });
  const readout = page.locator('.widget-slider .widget-readout').first();
  const before = (await readout.innerText({ timeout: 10000 }).catch(() => '')).trim();

  // move the slider: click its handle, press ArrowRight
  const handle = page.locator('.widget-slider .noUi-handle').first();
  const hasSlider = await handle.waitFor({ timeout: 10000 }).then(() => true, () => false);
  check('ipywidgets slider present', hasSlider, before ? `value ${before}` : '');
  if (hasSlider) {
    await handle.click();
    await handle.focus(); // the keys go to the handle even if the click landed beside it
    for (let i = 0; i < presses; i += 1) {
      await page.keyboard.press('ArrowRight');
      await sleep(150);
    }
    await page.mouse.click(5, 5); // blur: continuous_update=False sends on change
  }
  const after = (await readout.innerText({ timeout: 10000 }).catch(() => '')).trim();
  check('slider value changed', hasSlider && after !== before, `${before} -> ${after}`);
  if (hasSlider && after !== before) summary.slider = `slider moved ${before} -> ${after}`;
  // wait (bounded) for the kernel to redraw: the view changed, is painted, and holds still
  // (each ArrowRight sends one value, so the view steps through the layers before it settles)
  let second = null;
  let diff = null;
  let settled = false;
  let prev = first;
  const tw = Date.now();
  while (Date.now() - tw < 45000) {
    await sleep(2000);
    second = await painted();
    diff = await imageDiff(page, first.buf, second.buf);
    const still = await imageDiff(page, prev.buf, second.buf);
    prev = second;
    if (diff.changed > CHANGED && still.changed < STILL && isPainted(second.stats)) { settled = true; break; }
  }
  log(`view settled: ${settled} after ${((Date.now() - tw) / 1000).toFixed(1)} s`);
  fs.writeFileSync(shot('4_view_after'), second.buf);
  await sliderCell.scrollIntoViewIfNeeded().catch(() => {});
  await page.screenshot({ path: shot('3_page_after') });
  check('3D view still painted after the slider moved', isPainted(second.stats), describe(second.stats));
  check('3D view changed after the slider moved, and settled', diff.changed > CHANGED && settled,
    `${(100 * diff.changed).toFixed(2)} % of the view's pixels changed (max channel delta ${diff.maxDelta})`);
  summary.redraw = diff.changed > CHANGED && settled ? `view redrawn (${(100 * diff.changed).toFixed(2)} % of pixels)` : 'view NOT redrawn';

  if (!settled) {
    // Diagnosis: does the view show the new state once the view itself asks for a render?
    const box = await iframe.boundingBox();
    const cx = box.x + box.width * 0.55;
    const cy = box.y + box.height * 0.55;
    await page.mouse.move(cx, cy);
    await page.mouse.down();
    await page.mouse.move(cx + 4, cy + 2, { steps: 4 });
    await page.mouse.up();
    await sleep(4000);
    const third = await painted();
    fs.writeFileSync(shot('5_view_after_nudge'), third.buf);
    const d3 = await imageDiff(page, second.buf, third.buf);
    log(`diagnosis: after a 4 px drag inside the view, ${(100 * d3.changed).toFixed(2)} % of pixels changed; now ${describe(third.stats)}`);
  }
  status = checks.every((c) => c.ok) ? 0 : 1;
} catch (e) {
  const msg = String(e).split('\n')[0];
  if (/nothing more to check/.test(msg)) {
    log('done:', msg.replace(/^Error: /, ''));
    status = checks.every((c) => c.ok) ? 0 : 1;
  } else {
    log('FAIL', 'trial aborted:', msg);
    status = 1;
  }
} finally {
  clearTimeout(watchdog);
  await context.close().catch(() => {});
  fs.rmSync(userDir, { recursive: true, force: true });
}
check('no console errors', consoleErrors.length === 0, consoleErrors.slice(0, 3).join(' | '));
if (consoleErrors.length) status = 1;
writeResult(status);
console.log(`${checks.filter((c) => c.ok).length} passed, ${checks.filter((c) => !c.ok).length} failed`);
process.exit(status);

function summaryLine(st) {
  const parts = [summary.cells || 'cells not run', summary.view, summary.slider];
  if (summary.redraw) parts.push(summary.redraw);
  parts.push(`console errors: ${consoleErrors.length}`);
  if (launcherProbe) parts.push(`trame launcher probe (POST /paraview/ 405): ${launcherProbe}`);
  return `${st === 0 ? 'PASS' : 'FAIL'} ${stem}: ${parts.join('; ')}`;
}

function writeResult(st) {
  const line = summaryLine(st);
  fs.writeFileSync(path.join(outDir, `${stem}_trial.json`),
    JSON.stringify({ notebook, base, checks, status: st, summary: line, consoleErrors, launcherProbe }, null, 2));
  fs.writeFileSync(path.join(outDir, `${stem}_trial.log`), logLines.join('\n') + '\n');
  fs.writeFileSync(path.join(outDir, `${stem}_summary.txt`), line + '\n');
  console.log(`SUMMARY ${line}`);
}

// --- PNG helpers: decode in the page (no npm image library needed) ----------------------------
async function imageStats(page, buf) {
  // below the view's toolbar: share of black pixels, and of "content" (neither near-black nor
  // near-white: the coloured mesh, scalar bar, text)
  return page.evaluate(async (b64) => {
    const img = new Image();
    img.src = `data:image/png;base64,${b64}`;
    await img.decode();
    const c = new OffscreenCanvas(img.width, img.height);
    const g = c.getContext('2d');
    g.drawImage(img, 0, 0);
    const top = Math.min(70, Math.floor(img.height / 4));
    const d = g.getImageData(0, top, img.width, img.height - top).data;
    let black = 0;
    let content = 0;
    for (let i = 0; i < d.length; i += 4) {
      const hi = Math.max(d[i], d[i + 1], d[i + 2]);
      const lo = Math.min(d[i], d[i + 1], d[i + 2]);
      if (hi < 20) black += 1;
      else if (lo < 235) content += 1;
    }
    const n = d.length / 4;
    return { w: img.width, h: img.height, black: black / n, content: content / n };
  }, buf.toString('base64'));
}

function isPainted(st) {
  return st.black < 0.5 && st.content > 0.01;
}

function describe(st) {
  return `${(100 * st.content).toFixed(1)} % content, ${(100 * st.black).toFixed(1)} % black, ${st.w}x${st.h} px`;
}

async function imageDiff(page, a, b) {
  return page.evaluate(async ([a64, b64]) => {
    const load = async (s) => {
      const img = new Image();
      img.src = `data:image/png;base64,${s}`;
      await img.decode();
      const c = new OffscreenCanvas(img.width, img.height);
      const g = c.getContext('2d');
      g.drawImage(img, 0, 0);
      return g.getImageData(0, 0, img.width, img.height);
    };
    const [x, y] = await Promise.all([load(a64), load(b64)]);
    if (x.width !== y.width || x.height !== y.height) return { changed: 1, maxDelta: 255 };
    let n = 0;
    let maxDelta = 0;
    for (let i = 0; i < x.data.length; i += 4) {
      const dd = Math.max(Math.abs(x.data[i] - y.data[i]), Math.abs(x.data[i + 1] - y.data[i + 1]), Math.abs(x.data[i + 2] - y.data[i + 2]));
      if (dd > 24) n += 1;
      maxDelta = Math.max(maxDelta, dd);
    }
    return { changed: n / (x.width * x.height), maxDelta };
  }, [a.toString('base64'), b.toString('base64')]);
}
