#!/usr/bin/env node
// The dashboard in a real browser (Debian's chromium through playwright-core), against a real
// driftlabd and the bridge, asserting what a person would see: the page loads; a bad plan from
// the form is refused with the server's message naming the bad field; the surfaces are offered,
// tarmac first; a plan job draws its track map (inked, in several speed colours) and names its
// surface (tarmac, the default); a training job's curve appears and grows while it runs, with
// its curriculum stages, and cancel shows it cancelled; the laps table lists the plan's lap with
// its surface, draws it, and filters; a plan on gravel chosen in the form shows gravel in the
// job, the map, the laps and the runs, and the surface filter tells the two apart; selected runs
// compare, surfaces included. The jobs table's executor column shows where a job runs (local, or
// Slurm's batch job, state and node) and cuts a long pending reason and a long progress text to
// their widths. The bridge's job stream resumes from Last-Event-ID. The research views (track
// view, plots along s, deep links, a lap saved from Python, scalars, comparison) are checked by
// views.js at the points of this run where their data exists; studies (the form, a study run to
// the end, its cells and results tables against GetStudy, cancel and resume) by studies.js.
//
//   DRIFTLAB_BIN_DIR=build/bin node client/dashboard/test/browser_test.js
//
// DRIFTLAB_BIN_DIR holds driftlabd (default build/bin); CHROMIUM the browser (/usr/bin/chromium);
// DASHBOARD_SCREENSHOT=FILE.png saves the page at the end.
'use strict';

const {spawn} = require('child_process');
const fs = require('fs');
const http = require('http');
const os = require('os');
const path = require('path');
const {chromium} = require('playwright-core');
const views = require('./views');
const studyViews = require('./studies');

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

function check(ok, what) {
  if (!ok) throw new Error(what);
}

const text = async (page, selector) => (await page.innerText(selector)).replace(/\s+/g, ' ').trim();

// The SSE events of GET url with the given Last-Event-ID, until the stream ends: [{id, event}].
function readEvents(url, lastEventId) {
  return new Promise((resolve, reject) => {
    const req = http.get(url, {headers: {'Last-Event-ID': String(lastEventId)}}, (res) => {
      let body = '';
      res.on('data', (d) => { body += d; });
      res.on('end', () => {
        resolve(body.split('\n\n').filter((b) => /event:/.test(b)).map((b) => ({
          id: (b.match(/^id: (\d+)$/m) || [])[1], event: b.match(/^event: (\w+)$/m)[1]})));
      });
    });
    req.on('error', reject);
    req.setTimeout(20000, () => req.destroy(new Error('the watch stream did not end')));
  });
}

// Pixels drawn on the map and how many speed colours (hue buckets of 30°) they use.
function mapInk(page) {
  return page.evaluate(() => {
    const c = document.getElementById('map');
    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
    let inked = 0;
    const hues = new Set();
    for (let i = 0; i < d.length; i += 4) {
      if (d[i + 3] === 0) continue;
      inked++;
      const [r, g, b] = [d[i], d[i + 1], d[i + 2]];
      const max = Math.max(r, g, b), min = Math.min(r, g, b);
      if (max - min < 60) continue;  // Grey edges of the antialiasing.
      let h = max === r ? (g - b) / (max - min) : max === g ? 2 + (b - r) / (max - min) : 4 + (r - g) / (max - min);
      h = (h * 60 + 360) % 360;
      hues.add(Math.floor(h / 30));
    }
    return {inked, hues: hues.size};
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
    const page = await browser.newPage({viewport: {width: 1400, height: 1000}});
    const errors = [];
    page.on('pageerror', (e) => errors.push(String(e)));
    await page.goto(url);
    await page.waitForFunction(() => document.getElementById('server-info').textContent.startsWith('driftlabd'));
    console.log('page loaded:', await text(page, '#server-info'));
    await page.waitForFunction(() => /no jobs yet/.test(document.getElementById('jobs').textContent));

    // Where a job runs, in the executor column: constructed jobs (a local one, Slurm ones running,
    // pending with a long reason, not yet submitted, and one from a server that does not say)
    // rendered as the job stream would, read back, then the real (empty) list again.
    const headers = await page.$$eval('#jobs thead th', (ths) => ths.map((th) => th.textContent.trim()));
    check(headers.join('|') === 'job|kind|state|executor|progress||created', `the jobs table's columns: ${headers}`);
    const longReason = 'ReqNodeNotAvail, UnavailableNodes:node[001-128],gpu[01-64] (the cluster is in maintenance)';
    const cells = await page.evaluate((reason) => {
      const job = (n, execution) => ({name: `jobs/${n}`, kind: 'JOB_KIND_TRAIN', state: 'JOB_STATE_QUEUED', progress: 0,
        progress_text: n === 903 ? `episode 201/300, stage 3 (senato), collision, ${reason}` : '', create_time: null, execution});
      const real = jobOrder.map((n) => jobsByName[n]);
      renderJobs([
        job(901, {executor: 'local', node: 'host-a', slurm_job_id: '', slurm_state: '', slurm_reason: '', attempt: 0,
          last_heartbeat_time: null}),
        job(902, {executor: 'slurm', slurm_job_id: '1234', slurm_state: 'RUNNING', slurm_reason: 'None', node: 'node1',
          attempt: 1, last_heartbeat_time: {seconds: Math.floor(Date.now() / 1000) - 3, nanos: 0}}),
        job(903, {executor: 'slurm', slurm_job_id: '1235', slurm_state: 'PENDING', slurm_reason: reason, node: '',
          attempt: 2, last_heartbeat_time: null}),
        job(904, {executor: 'slurm', slurm_job_id: '', slurm_state: '', slurm_reason: '', node: '', attempt: 0,
          last_heartbeat_time: null}),
        job(905, null),
      ]);
      const out = [...document.querySelectorAll('#jobs tbody tr')].map((tr) => {
        const span = tr.cells[3].querySelector('span.executor');
        const progress = tr.querySelector('span.progress-text');
        return {text: span.textContent, title: span.title, width: span.getBoundingClientRect().width,
          cut: span.scrollWidth > span.clientWidth,
          em: parseFloat(getComputedStyle(span).fontSize),
          progress: {title: progress.title, width: progress.getBoundingClientRect().width, cut: progress.scrollWidth > progress.clientWidth}};
      });
      renderJobs(real);
      return out;
    }, longReason);
    console.log('executor cells:', JSON.stringify(cells.map((c) => c.text)));
    check(cells.map((c) => c.text).join('|') === `local|slurm 1234 RUNNING node1|slurm 1235 PENDING (${longReason})|slurm|`,
      `the executor cells: ${JSON.stringify(cells)}`);
    check(cells[0].title === 'local on host-a', `the local job's title: ${cells[0].title}`);
    check(/^slurm batch job 1234 \(RUNNING\) on node1, attempt 1, last heartbeat \d+ s ago$/.test(cells[1].title),
      `the running job's title: ${cells[1].title}`);
    check(cells[2].title === `slurm batch job 1235 (PENDING: ${longReason}), attempt 2`, `the pending job's title: ${cells[2].title}`);
    check(cells[2].cut && cells[2].width <= 18 * cells[2].em + 1,
      `the long pending reason is not cut to its column (${cells[2].width} px): ${JSON.stringify(cells[2])}`);
    check(!cells[1].cut, `a short Slurm state is cut: ${JSON.stringify(cells[1])}`);
    // A long progress text is cut to its column too (16em), whole in its title.
    check(cells[2].progress.cut && cells[2].progress.width <= 16 * cells[2].em + 1 &&
      cells[2].progress.title === `episode 201/300, stage 3 (senato), collision, ${longReason}`,
      `the long progress text: ${JSON.stringify(cells[2].progress)}`);
    check(/no jobs yet/.test(await text(page, '#jobs')), 'the real job list is not back');
    // The surfaces come from the server, tarmac (the default) first, in the form and the lap filter.
    await page.waitForFunction(() => document.querySelectorAll('#lap-surface option').length > 1);
    const options = async (sel) => page.$$eval(`${sel} option`, (os) => os.map((o) => o.textContent.trim()));
    const formSurfaces = await options('#submit-surface');
    console.log('surfaces:', formSurfaces.join(', '));
    check(formSurfaces.join(' ') === 'default tarmac gravel snow', `the form's surfaces: ${formSurfaces}`);
    check((await options('#lap-surface')).join(' ') === 'any tarmac gravel snow', 'the lap filter\'s surfaces');

    // A bad plan from the form: the server's message and the bad field beside the form, the input
    // marked, and no job.
    await page.selectOption('#submit-kind', 'plan');
    await page.fill('#submit-track', 'senato');
    await page.fill('#submit-ds', '500');
    await page.click('#submit-form button[type=submit]');
    await page.waitForFunction(() => document.getElementById('submit-error').textContent.length > 0);
    const refusal = await text(page, '#submit-error');
    console.log('bad plan refused:', refusal);
    check(/job\.spec\.plan\.ds_m/.test(refusal), `the refusal does not name job.spec.plan.ds_m: ${refusal}`);
    check(/INVALID_ARGUMENT/.test(refusal), `the refusal does not say INVALID_ARGUMENT: ${refusal}`);
    check(/500/.test(refusal), `the refusal does not quote the bad value 500: ${refusal}`);
    check(await page.$eval('#submit-ds', (e) => e.classList.contains('invalid')), 'the ds input is not marked invalid');
    await page.waitForTimeout(1500);  // A list update would show a job by now.
    check(/no jobs yet/.test(await text(page, '#jobs')), 'a refused plan made a job');

    // A plan job from the form: the error goes, the job succeeds and the map draws the plan.
    await page.fill('#submit-ds', '');
    await page.click('#submit-form button[type=submit]');
    await page.waitForFunction(() => /^Plan \d+: senato on tarmac, /.test(document.getElementById('map-title').textContent),
      null, {timeout: 90000});
    check((await text(page, '#submit-error')) === '', 'the old refusal is still shown');
    check(!(await page.$eval('#submit-ds', (e) => e.classList.contains('invalid'))), 'the ds input is still marked');
    const planDetail = await text(page, '#job-detail');
    console.log('plan job:', planDetail);
    check(/succeeded/.test(planDetail) && /lap time \d+\.\d{3} s/.test(planDetail), `plan job detail: ${planDetail}`);
    check(/surface tarmac/.test(planDetail), `the plan job does not show its surface: ${planDetail}`);
    console.log('map:', await text(page, '#map-title'), '|', await text(page, '#map-legend'));
    const planInk = await mapInk(page);
    console.log('map ink:', planInk);
    check(planInk.inked > 1000, `the map has only ${planInk.inked} drawn pixels`);
    check(planInk.hues >= 3, `the map uses ${planInk.hues} colours, not a speed scale`);
    check(/speed \(m\/s\) \d+\.\d \d+\.\d/.test(await text(page, '#map-legend')), 'no speed legend');
    await page.waitForFunction(() => /succeeded/.test(document.querySelector('#jobs tbody tr').innerText), null,
      {timeout: 5000});
    await views.checkTrackView(page);

    // The bridge's stream resumes after Last-Event-ID: an ended job replays only what followed.
    const planName = await page.$eval('#jobs tbody tr', (tr) => tr.dataset.job);
    const planJob = await page.evaluate((n) => fetch(`/api/${n}`).then((r) => r.json()), planName);
    // The server's local executor: the job's execution comes through the bridge, and its cell
    // reads "local" (its tooltip names the host); the header names the executor.
    check(planJob.execution && planJob.execution.executor === 'local' && planJob.execution.node === os.hostname(),
      `the bridge's job has no local execution: ${JSON.stringify(planJob.execution)}`);
    const planCell = await page.$eval('#jobs tbody tr span.executor', (s) => ({text: s.textContent, title: s.title}));
    check(planCell.text === 'local' && planCell.title === `local on ${os.hostname()}`,
      `the plan job's executor cell: ${JSON.stringify(planCell)}`);
    check(/ · local executor · /.test(await text(page, '#server-info')), `the header: ${await text(page, '#server-info')}`);
    const resumed = await readEvents(`${url}api/${planName}/watch`, planJob.last_sequence - 1);
    console.log(`watch ${planName} after ${planJob.last_sequence - 1}:`, JSON.stringify(resumed));
    check(resumed.length === 2 && Number(resumed[0].id) === planJob.last_sequence && resumed[1].event === 'end',
      `the resumed stream is not [event ${planJob.last_sequence}, end]`);

    // A training job with a short curriculum: its return curve appears and grows while it runs,
    // the stage boundaries are listed, and cancel shows it cancelled.
    await page.selectOption('#submit-kind', 'train');
    await page.selectOption('#submit-preset', 'cl-tgrl');
    await page.fill('#submit-track', 'straight');
    await page.fill('#submit-episodes', '100000');
    await page.fill('#submit-stage2', '2');
    await page.fill('#submit-stage3', '4');
    await page.click('#submit-form button[type=submit]');
    const points = async () => Number(((await text(page, '#curve-episode_return .caption')).match(/^(\d+) points/) || [])[1]);
    await page.waitForFunction(() => {
      const c = document.querySelector('#curve-episode_return .caption');
      return c && Number((c.textContent.match(/^(\d+) points/) || [])[1]) >= 2;
    }, null, {timeout: 60000});
    const first = await points();
    await page.waitForFunction((n) => Number((document.querySelector('#curve-episode_return .caption').textContent
      .match(/^(\d+) points/) || [])[1]) > n + 2, first, {timeout: 60000});
    const later = await points();
    console.log(`return curve grew from ${first} to ${later} points:`, await text(page, '#curve-episode_return .caption'));
    await page.waitForFunction(() => /stage 3 from episode 4/.test(document.getElementById('stages').textContent),
      null, {timeout: 60000});
    console.log(await text(page, '#stages'));
    const trainDetail = await text(page, '#job-detail');
    check(/running/.test(trainDetail), `the training job is not shown running: ${trainDetail}`);
    check(/cl-tgrl/.test(trainDetail) && /straight/.test(trainDetail), `the job's spec is not shown: ${trainDetail}`);
    await page.click('#cancel-job');
    await page.waitForFunction(() => /cancelled/.test(document.getElementById('job-detail').textContent), null,
      {timeout: 60000});
    const cancelled = await text(page, '#job-detail');
    console.log('after cancel:', cancelled);
    check(/CANCELLED/.test(cancelled), `the cancelled job shows no CANCELLED status: ${cancelled}`);
    check(!(await page.$('#cancel-job')), 'a cancelled job still offers cancel');

    // The laps table lists the plan's lap; a click draws it; a lap-time bound filters it out.
    await page.fill('#lap-method', 'mlt-plan');
    await page.click('#lap-filters button');
    await page.waitForFunction(() => /mlt-plan/.test(document.querySelector('#laps tbody').textContent));
    const lapRow = await text(page, '#laps tbody tr');
    console.log('laps table:', lapRow);
    check(/senato tarmac mlt-plan \d+\.\d{3}/.test(lapRow), `the plan's lap row: ${lapRow}`);
    const planLap = await page.$eval('#laps tbody tr', (tr) => tr.dataset.lap);
    await views.checkDeepLinks(page, url, planLap, planJob.plan_result.plan);
    await page.click('#laps tbody tr');
    await page.waitForFunction(() => /^Lap \d+: senato on tarmac, mlt-plan, \d+\.\d{3} s/.test(
      document.getElementById('map-title').textContent));
    check((await mapInk(page)).inked > 1000, 'the lap is not drawn');
    await page.fill('#lap-max', '1');
    await page.click('#lap-filters button');
    await page.waitForFunction(() => /no laps match/.test(document.querySelector('#laps tbody').textContent));

    // A plan on gravel, chosen in the form: the job, the map, the laps and the runs say gravel,
    // and the lap filter's surface keeps each plan's lap to its own surface.
    await page.selectOption('#submit-kind', 'plan');
    await page.fill('#submit-track', 'straight');
    await page.fill('#submit-ds', '2');
    await page.selectOption('#submit-surface', 'surfaces/gravel');
    await page.click('#submit-form button[type=submit]');
    await page.waitForFunction(() => /^Plan \d+: straight on gravel, /.test(document.getElementById('map-title').textContent),
      null, {timeout: 90000});
    const gravelDetail = await text(page, '#job-detail');
    console.log('gravel plan job:', gravelDetail);
    check(/succeeded/.test(gravelDetail) && /surface gravel/.test(gravelDetail) && /straight, on gravel/.test(gravelDetail),
      `the gravel plan job does not show gravel: ${gravelDetail}`);
    const lapTexts = async () => page.$$eval('#laps tbody tr', (rows) => rows.map((r) => r.innerText.replace(/\s+/g, ' ').trim()));
    const filterLaps = async (surface, want) => {
      await page.fill('#lap-max', '');
      await page.selectOption('#lap-surface', surface);
      await page.click('#lap-filters button');
      await page.waitForFunction((w) => new RegExp(w).test(document.querySelector('#laps tbody').textContent), want);
      return lapTexts();
    };
    const gravelLaps = await filterLaps('surfaces/gravel', 'straight');
    console.log('laps on gravel:', JSON.stringify(gravelLaps));
    check(gravelLaps.length === 1 && /straight gravel mlt-plan \d+\.\d{3}/.test(gravelLaps[0]), `laps on gravel: ${gravelLaps}`);
    const tarmacLaps = await filterLaps('surfaces/tarmac', 'senato');
    check(tarmacLaps.length === 1 && /senato tarmac mlt-plan/.test(tarmacLaps[0]), `laps on tarmac: ${tarmacLaps}`);
    const snowLaps = await filterLaps('surfaces/snow', 'no laps match');
    check(snowLaps.length === 1, `laps on snow: ${snowLaps}`);
    await page.waitForFunction(() => /plan gravel succeeded/.test(document.querySelector('#runs tbody').innerText.replace(/\s+/g, ' ')),
      null, {timeout: 15000});

    // Run comparison: both runs side by side with their states and params.
    await page.waitForFunction(() => document.querySelectorAll('#runs tbody input[type=checkbox]').length >= 2,
      null, {timeout: 15000});
    const boxes = await page.$$('#runs tbody input[type=checkbox]');
    await boxes[0].check();
    await boxes[1].check();
    await page.click('#compare');
    await page.waitForFunction(() => document.querySelectorAll('#comparison th').length === 3);
    const comparison = await text(page, '#comparison');
    console.log('comparison:', comparison.slice(0, 300));
    check(/runs\/\d+ runs\/\d+/.test(comparison), `comparison header: ${comparison}`);
    check(/state (cancelled|succeeded)/.test(comparison) && /param track/.test(comparison), `comparison rows: ${comparison}`);
    check(/succeeded/.test(comparison) && /cancelled/.test(comparison), `comparison states: ${comparison}`);
    check(/surface (gravel tarmac|tarmac gravel)/.test(comparison), `comparison surfaces: ${comparison}`);
    await views.checkCompare(page);

    await views.checkPythonLap(page, server.match[1], planLap, BIN);
    const runList = await page.evaluate(() => fetch('/api/runs').then((r) => r.json()));
    const trainRun = runList.runs.find((r) => r.kind === 'JOB_KIND_TRAIN').name;
    const planRun = runList.runs.find((r) => r.kind === 'JOB_KIND_PLAN').name;
    await views.checkScalars(page, trainRun, planRun);
    await studyViews.checkStudies(page);

    if (process.env.DASHBOARD_SCREENSHOT) await page.screenshot({path: process.env.DASHBOARD_SCREENSHOT, fullPage: true});
    check(!errors.length, 'page errors: ' + errors.join('; '));
    console.log('dashboard browser test: ok');
  } finally {
    if (browser) await browser.close();
    for (const p of procs.reverse()) p.kill('SIGTERM');
    fs.rmSync(tmp, {recursive: true, force: true});
  }
}

main().catch((e) => { console.error('dashboard browser test FAILED:', e.message); process.exit(1); });
