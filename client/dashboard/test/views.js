// The research views in the browser (browser_test.js runs these against its server and page):
// the track view (boundaries, scale bar, legend, colour toggle, plots along s, the shared
// cursor, PNG and CSV export), deep links with back and forward, a lap saved from Python in the
// laps table, the scalars page of a real train job, and run comparison across a refresh. Each
// asserts what a person sees; a broken view fails its assert.
'use strict';

const {spawnSync} = require('child_process');
const fs = require('fs');
const path = require('path');

function check(ok, what) {
  if (!ok) throw new Error(what);
}
const text = async (page, selector) => (await page.innerText(selector)).replace(/\s+/g, ' ').trim();

// The file a click on `selector` downloads: {name, bytes}.
async function downloadOf(page, selector) {
  const [d] = await Promise.all([page.waitForEvent('download', {timeout: 10000}), page.click(selector)]);
  const file = await d.path();
  return {name: d.suggestedFilename(), bytes: fs.readFileSync(file), url: d.url()};
}

// The plan on the map: the track's edges (senato: 1000 CSV points a side), an equal-aspect
// fit to the track, a scale bar in metres, the colour legend and its toggle, the six plots
// along s with "s (m)" on the x-axis, the cursor shared both ways, and the exports.
async function checkTrackView(page) {
  const map = await page.$eval('#map', (c) => ({...c.dataset}));
  console.log('track map:', JSON.stringify(map));
  // The server sends senato's 370 m centreline every metre or so: both edges, one point each.
  check(Number(map.boundaryPoints) >= 2 * 370 && Number(map.boundaryPoints) <= 2 * 400,
    `senato's edges: ${map.boundaryPoints} points, not 2 x ~371`);
  check(map.fit === 'track', `the map is fitted to ${map.fit}, not the track`);
  check(/^\d+ m$/.test(map.scaleBar), `the scale bar's label: ${map.scaleBar}`);
  check(/edges from the server/.test(await text(page, '#track-info')), 'the track info');
  const legend = await text(page, '#map-legend');
  check(/^speed \(m\/s\) \d+\.\d \d+\.\d/.test(legend) && /plan \d+/.test(legend), `the legend: ${legend}`);
  await page.selectOption('#colour-by', 'sideslip');
  check(/^sideslip \(°\) -\d+\.\d \d+\.\d/.test(await text(page, '#map-legend')), `the sideslip legend: ${await text(page, '#map-legend')}`);
  await page.selectOption('#colour-by', 'speed');
  const plots = await page.$$eval('#s-plots .s-plot', (ds) => ds.map((d) => ({id: d.id,
    title: d.querySelector('.u-title').textContent, x: d.querySelector('.u-legend .u-series:first-child .u-label').textContent,
    series: Number(d.dataset.series)})));
  console.log('plots along s:', plots.map((p) => `${p.title} [${p.x}]`).join('; '));
  check(plots.map((p) => p.id).join(' ') === 's-plot-speed s-plot-sideslip s-plot-steer s-plot-throttle s-plot-offset s-plot-dt',
    `the plots along s: ${plots.map((p) => p.id)}`);
  check(plots.every((p) => p.x === 's (m)'), `an x-axis that is not s (m): ${JSON.stringify(plots)}`);
  // Hover on the speed plot: the map marks the plan's point there.
  const over = await page.$('#s-plot-speed .u-over');
  await over.scrollIntoViewIfNeeded();
  const box = await over.boundingBox();
  await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
  await page.waitForFunction(() => document.getElementById('map-cursor').dataset.cursor, null, {timeout: 3000}).catch(() => {});
  const cursor = await page.$eval('#map-cursor', (c) => c.dataset.cursor);
  console.log('map cursor from the speed plot:', cursor);
  check(/^\d+\.\d m: plans\/\d+$/.test(cursor), `the map's cursor after hovering the speed plot: '${cursor}'`);
  // Hover on the map, on the plan's line: the plots' cursor moves there.
  await page.$eval('#map', (c) => c.scrollIntoView({block: 'center'}));
  const p0 = await page.evaluate(() => {
    const it = trackView.items[0], f = trackView.map.frame, r = $('map').getBoundingClientRect();
    const i = Math.floor(it.s.length / 3);
    return {x: r.left + f.px(it.t.x_m[i]), y: r.top + f.py(it.t.y_m[i]), s: it.s[i]};
  });
  await page.mouse.move(p0.x, p0.y);
  await page.waitForTimeout(200);
  const plotS = await page.$eval('#s-plot-speed .u-legend .u-series:first-child .u-value', (e) => Number(e.textContent));
  console.log(`plots' cursor from the map: s = ${plotS} (point at ${p0.s.toFixed(1)} m)`);
  check(Math.abs(plotS - p0.s) < 2, `the plots' cursor is at s = ${plotS}, not near ${p0.s}`);
  // Exports: a PNG file of the plot and of the map, a CSV with a header row.
  const png = await downloadOf(page, '#s-plot-speed .export button:nth-child(1)');
  check(png.name === 'speed_along_s.png' && png.bytes.slice(1, 4).toString() === 'PNG' && png.bytes.length > 2000,
    `the speed plot's PNG: ${png.name}, ${png.bytes.length} bytes`);
  check(png.url.startsWith('data:image/png;base64,'), `the PNG's URL: ${png.url.slice(0, 30)}`);
  const mapPng = await downloadOf(page, '#map-export button:nth-child(1)');
  check(mapPng.bytes.slice(1, 4).toString() === 'PNG', 'the map PNG');
  const csv = (await downloadOf(page, '#s-plot-speed .export button:nth-child(2)')).bytes.toString().split('\n');
  console.log('speed CSV:', csv[0], '|', csv[1], `| ${csv.length - 2} rows`);
  check(/^s_m,plan \d+ speed \(m\/s\)$/.test(csv[0]) && /^-?\d+(\.\d+)?,\d+\.\d+/.test(csv[1]) && csv.length > 300,
    `the speed CSV: ${csv.slice(0, 2)}`);
}

// A deep link opens the lap (with its track's plan added, in the URL too); the page follows
// navigation into the URL, and back and forward.
async function checkDeepLinks(page, url, lap, plan) {
  const fresh = await page.context().browser().newPage({viewport: {width: 1400, height: 1000}});
  await fresh.goto(`${url}#/${lap}`);
  await fresh.waitForFunction((n) => new RegExp(`^Lap ${n}: senato on tarmac`).test(document.getElementById('map-title').textContent),
    lap.split('/')[1], {timeout: 15000});
  await fresh.waitForFunction((p) => location.hash === `#/laps/${p.lap}?with=${p.plan}`, {lap: lap.split('/')[1], plan}, {timeout: 5000});
  const legend = await text(fresh, '#map-legend');
  check(/lap \d+ \(mlt-plan\)/.test(legend) && /plan \d+/.test(legend), `the deep-linked lap's legend: ${legend}`);
  check(Number(await fresh.$eval('#s-plot-dt', (d) => d.dataset.series)) === 1, 'the lap has no Δt against the plan');
  await fresh.close();
  // Navigation writes the URL (a click on the lap's row); back returns to the plan, forward
  // to the lap.
  await page.evaluate((p) => { location.hash = `#/${p}`; }, plan);
  await page.waitForFunction(() => /^Plan /.test(document.getElementById('map-title').textContent));
  await page.click(`#laps tr[data-lap="${lap}"]`);
  await page.waitForFunction((l) => location.hash.startsWith(`#/${l}`) && /^Lap /.test(document.getElementById('map-title').textContent), lap);
  await page.goBack();
  await page.waitForFunction(() => /^Plan /.test(document.getElementById('map-title').textContent), null, {timeout: 5000});
  await page.goForward();
  await page.waitForFunction(() => /^Lap /.test(document.getElementById('map-title').textContent), null, {timeout: 5000});
  console.log('deep links: lap, plan, back, forward ok');
}

// A lap saved from Python (Client.save_lap, LapService.CreateLap) shows in the laps table by the
// periodic refresh alone, and on the map with the car drawn where its sideslip is above 15°.
async function checkPythonLap(page, grpcTarget, planLap, binDir) {
  await page.fill('#lap-max', '');
  await page.fill('#lap-method', '');
  await page.selectOption('#lap-surface', '');
  await page.click('#lap-filters button');
  await page.waitForFunction(() => /mlt-plan/.test(document.querySelector('#laps tbody').textContent));
  const trace = await page.evaluate((n) => fetch(`/api/${n}`).then((r) => r.json()).then((l) => l.trace), planLap);
  const script = `
import json, sys
import driftlab
t = json.load(sys.stdin)
cols = {k: t[k] for k in ("x_m", "y_m", "yaw_rad", "speed_mps", "sideslip_rad", "time_s")}
n = len(cols["x_m"])
# Drifts through the middle third: sideslip 0.35 rad (20 deg).
cols["sideslip_rad"] = [0.35 if n // 3 <= i < 2 * n // 3 else b for i, b in enumerate(cols["sideslip_rad"])]
lap = driftlab.Client(sys.argv[1]).save_lap(cols, track="senato", method="python:dashboard-test")
print(lap.name)
`;
  const root = path.join(__dirname, '..', '..', '..');
  const r = spawnSync('/usr/bin/python3', ['-c', script, grpcTarget], {input: JSON.stringify(trace), encoding: 'utf8',
    env: {...process.env, PYTHONPATH: path.join(root, 'client', 'python'),
      DRIFTLAB_PY_STUBS: process.env.DRIFTLAB_PY_STUBS || path.join(binDir, '..', 'python'), PYTHONDONTWRITEBYTECODE: '1'}});
  check(r.status === 0, `save_lap from Python failed: ${r.stderr}`);
  const name = r.stdout.trim();
  console.log('saved from Python:', name);
  await page.waitForFunction((n) => document.querySelector(`#laps tr[data-lap="${n}"]`), name, {timeout: 12000});
  const row = await text(page, `#laps tr[data-lap="${name}"]`);
  console.log('its row (by the refresh):', row);
  check(/senato tarmac python:dashboard-test/.test(row), `the Python lap's row: ${row}`);
  await page.click(`#laps tr[data-lap="${name}"]`);
  await page.waitForFunction((n) => new RegExp(`^Lap ${n}: senato on tarmac, python:dashboard-test`).test(
    document.getElementById('map-title').textContent), name.split('/')[1]);
  const cars = Number(await page.$eval('#map', (c) => c.dataset.cars));
  console.log('cars drawn on the Python lap:', cars);
  check(cars >= 3, `the drifting third of the Python lap draws ${cars} cars`);
}

// The scalars page of the (cancelled) train run: every stored key charted, the x-axis choice
// titled, the curriculum stages marked (1 at 0, 2 at 2, 3 at 4); two runs overlaid.
async function checkScalars(page, trainRun, planRun) {
  await page.evaluate((r) => { location.hash = `#/runs/${r.split('/')[1]}`; }, trainRun);
  await page.waitForFunction(() => document.querySelector('#scalar-episode_return'), null, {timeout: 15000});
  const keys = await text(page, '#scalars-keys');
  console.log('scalars:', keys);
  for (const k of ['episode_return', 'episode_length', 'progress_m', 'env_steps', 'stage']) {
    check(new RegExp(`\\b${k}\\b`).test(keys) && await page.$(`#scalar-${k}`), `no ${k} chart: ${keys}`);
  }
  const xLabel = () => page.$eval('#scalar-episode_return .u-legend .u-series:first-child .u-label', (e) => e.textContent);
  check((await xLabel()) === 'episode', `the x-axis: ${await xLabel()}`);
  const marks = Number(await page.$eval('#scalar-episode_return', (d) => d.dataset.stageMarks));
  check(marks === 3 && /stage 1 at 0, stage 2 at 2, stage 3 at 4/.test(await text(page, '#scalars-stages')),
    `stage marks: ${marks}, ${await text(page, '#scalars-stages')}`);
  await page.selectOption('#scalars-x', 'env_steps');
  check((await xLabel()) === 'env steps', `the env-steps x-axis: ${await xLabel()}`);
  await page.selectOption('#scalars-x', 'wall_time');
  check((await xLabel()) === 'wall time (s)', `the wall-time x-axis: ${await xLabel()}`);
  await page.selectOption('#scalars-x', 'episode');
  const csv = (await downloadOf(page, '#scalar-episode_return .export button:nth-child(2)')).bytes.toString().split('\n');
  check(csv[0] === `episode,${trainRun} episode_return,${trainRun} episode_return smoothed`, `the scalar CSV header: ${csv[0]}`);
  // Two runs: lap_time_s is stored by both (training laps and the solver's progress).
  await page.evaluate((p) => { location.hash = `#/scalars?runs=${p.map((r) => r.split('/')[1]).join(',')}`; }, [trainRun, planRun]);
  await page.waitForFunction(() => /runs\/\d+, runs\/\d+/.test(document.getElementById('scalars-title').textContent));
  await page.waitForFunction(() => /max_scaled_defect/.test(document.getElementById('scalars-keys').textContent), null, {timeout: 10000});
  const labels = await page.$$eval('#scalar-episode_return .u-legend .u-series .u-label', (es) => es.map((e) => e.textContent));
  console.log('overlaid runs on episode_return:', labels.join(' | '));
  check(await page.$('#scalar-max_scaled_defect') && await page.$('#scalar-episode_return'), 'the two runs\' keys');
}

// Run comparison keeps its selection across the runs' 5 s refresh, and shows seed, duration
// and best lap; its URL opens it.
async function checkCompare(page) {
  const before = Number(await page.$eval('#runs', (t) => t.dataset.refreshes || 0));
  await page.waitForFunction((n) => Number(document.getElementById('runs').dataset.refreshes || 0) > n, before, {timeout: 8000});
  const checked = await page.$$eval('#runs tbody input:checked', (cs) => cs.length);
  const heads = await page.$$eval('#comparison th', (ths) => ths.length);
  check(checked === 2 && heads === 3, `after a refresh: ${checked} runs ticked, ${heads - 1} compared`);
  const comparison = await text(page, '#comparison');
  check(/seed \d+ \d+/.test(comparison) && /duration s \d+\.\d/.test(comparison) && /best lap s (\d+\.\d{3} \(mlt-plan\)|–)/.test(comparison),
    `seed, duration, best lap: ${comparison.slice(0, 400)}`);
  const hash = await page.evaluate(() => location.hash);
  check(/^#\/compare\?runs=\d+,\d+$/.test(hash), `the comparison's URL: ${hash}`);
  console.log('comparison kept across a refresh:', hash);
}

module.exports = {checkTrackView, checkDeepLinks, checkPythonLap, checkScalars, checkCompare};
