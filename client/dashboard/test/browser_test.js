#!/usr/bin/env node
// The dashboard in a real browser (Debian's chromium through playwright-core), against a real
// driftlabd and the bridge: the page loads, a plan job's map is drawn, a training job's curve
// appears and grows while it runs, and the laps table lists the plan's lap.
//
//   node client/dashboard/test/browser_test.js [--bin build/bin]
'use strict';

const {spawn} = require('child_process');
const fs = require('fs');
const os = require('os');
const path = require('path');
const {chromium} = require('playwright-core');

const ROOT = path.join(__dirname, '..', '..', '..');
const BIN = process.env.DRIFTLAB_BIN_DIR || path.join(ROOT, 'build', 'bin');
const CHROMIUM = process.env.CHROMIUM || '/usr/bin/chromium';

function startAndWait(cmd, args, pattern, what) {
  return new Promise((resolve, reject) => {
    const child = spawn(cmd, args, {stdio: ['ignore', 'pipe', 'pipe']});
    let out = '';
    const timer = setTimeout(() => reject(new Error(`${what} did not start:\n${out}`)), 30000);
    const onData = (d) => {
      out += d;
      const m = out.match(pattern);
      if (m) { clearTimeout(timer); resolve({child, match: m}); }
    };
    child.stdout.on('data', onData);
    child.stderr.on('data', onData);
    child.on('exit', (code) => reject(new Error(`${what} exited ${code}:\n${out}`)));
  });
}

async function main() {
  const tmp = fs.mkdtempSync(path.join(os.tmpdir(), 'driftlab-dash-'));
  const procs = [];
  let browser;
  try {
    const server = await startAndWait(path.join(BIN, 'driftlabd'),
      ['serve', '--listen', '127.0.0.1:0', '--db', path.join(tmp, 'd.db')], /serving on (127\.0\.0\.1:\d+)/, 'driftlabd');
    procs.push(server.child);
    const bridge = await startAndWait('node', [path.join(__dirname, '..', 'server.js'), '--grpc', server.match[1],
      '--listen', '127.0.0.1:0'], /dashboard: (http:\/\/127\.0\.0\.1:\d+\/)/, 'the bridge');
    procs.push(bridge.child);
    const url = bridge.match[1];

    browser = await chromium.launch({executablePath: CHROMIUM, args: ['--no-sandbox', '--headless=new']});
    const page = await browser.newPage();
    const errors = [];
    page.on('pageerror', (e) => errors.push(String(e)));
    await page.goto(url);
    await page.waitForFunction(() => document.getElementById('server-info').textContent.startsWith('driftlabd'));
    console.log('page loaded:', await page.textContent('#server-info'));

    // A plan job from the form: the map draws the plan.
    await page.selectOption('#submit-kind', 'plan');
    await page.fill('#submit-track', 'senato');
    await page.click('#submit-form button');
    await page.waitForFunction(() => Number(document.getElementById('map').dataset.points) > 100, null, {timeout: 60000});
    console.log('plan drawn with', await page.getAttribute('#map', 'data-points'), 'points');
    // The canvas really has coloured pixels.
    const inked = await page.evaluate(() => {
      const c = document.getElementById('map');
      const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
      let n = 0;
      for (let i = 3; i < d.length; i += 4) n += d[i] > 0;
      return n;
    });
    if (inked < 500) throw new Error(`the map has only ${inked} drawn pixels`);

    // A training job: its return curve appears and grows while it runs.
    await page.selectOption('#submit-kind', 'train');
    await page.selectOption('#submit-preset', 'cl-rl');
    await page.fill('#submit-track', 'straight');
    await page.fill('#submit-episodes', '100000');
    await page.click('#submit-form button');
    await page.waitForFunction(() => {
      const d = document.getElementById('curve-episode_return');
      return d && Number(d.dataset.points) >= 2;
    }, null, {timeout: 60000});
    const first = Number(await page.getAttribute('#curve-episode_return', 'data-points'));
    await page.waitForFunction((n) => Number(document.getElementById('curve-episode_return').dataset.points) > n + 2,
      first, {timeout: 60000});
    const later = Number(await page.getAttribute('#curve-episode_return', 'data-points'));
    console.log(`return curve grew from ${first} to ${later} points`);
    const state = await page.textContent('#job-detail');
    if (!/running/.test(state)) throw new Error(`the training job is not shown running: ${state}`);
    await page.click('#cancel-job');
    await page.waitForFunction(() => /cancelled/.test(document.getElementById('job-detail').textContent), null, {timeout: 60000});

    // The laps table lists the plan's lap.
    await page.fill('#lap-method', 'mlt-plan');
    await page.click('#lap-filters button');
    await page.waitForFunction(() => document.querySelectorAll('#laps tbody tr').length >= 1);
    console.log('laps table:', (await page.textContent('#laps tbody tr')).replace(/\s+/g, ' ').trim());
    if (errors.length) throw new Error('page errors: ' + errors.join('; '));
    console.log('dashboard browser test: ok');
  } finally {
    if (browser) await browser.close();
    for (const p of procs.reverse()) p.kill('SIGTERM');
    fs.rmSync(tmp, {recursive: true, force: true});
  }
}

main().catch((e) => { console.error('dashboard browser test FAILED:', e.message); process.exit(1); });
