// The studies views in the browser (browser_test.js runs this against its server and page): a
// study made through the form (plan, classical and cl-rl with 2 seeds and a 2000 env-step budget
// on hairpin, gravel, 2 evaluation laps) runs to the end on its page without a reload; the list
// row says succeeded and 4/4 cells; the cells table's rows and the results table's rows (mean ±
// sd over seeds, computed here again) read what GetStudy returns; the reference plan, the laps
// and the train run link to their views; the CSV has the results' rows. Refused creates (no
// method, an unknown track) show the server's message naming the field and mark the input. A
// long study shows its training cell's progress, cancels and resumes from its page, and a cancel
// of a study no longer running shows the server's refusal.
'use strict';

const fs = require('fs');

function check(ok, what) {
  if (!ok) throw new Error(what);
}
const text = async (page, selector) => (await page.innerText(selector)).replace(/\s+/g, ' ').trim();
const fmt = (v, d) => (v === null || v === undefined || Number.isNaN(v) ? '–' : Number(v).toFixed(d));
const bare = (name) => String(name).split('/').pop();
const rowsOf = (page, table) => page.$$eval(`#${table} tbody tr`, (trs) => trs.map((tr) =>
  [...tr.cells].map((td) => td.innerText.replace(/\s+/g, ' ').trim())));

// {mean, sd} over values (sd with n - 1, from two values on) as the results table writes it.
function spread(values, d) {
  if (!values.length) return '–';
  const mean = values.reduce((a, b) => a + b, 0) / values.length;
  if (values.length < 2) return fmt(mean, d);
  const sd = Math.sqrt(values.reduce((a, v) => a + (v - mean) ** 2, 0) / (values.length - 1));
  return `${fmt(mean, d)} ± ${fmt(sd, d)}`;
}

async function setForm(page, {methods, tracks, surfaces = [], seeds = '', steps = '', laps = '', name = ''}) {
  await page.fill('#study-name', name);
  for (const box of await page.$$('#study-methods input, #study-surfaces input')) await box.uncheck();
  for (const m of methods) await page.check(`#study-methods input[value="${m}"]`);
  for (const s of surfaces) await page.check(`#study-surfaces input[value="surfaces/${s}"]`);
  await page.fill('#study-tracks', tracks);
  await page.fill('#study-seeds', String(seeds));
  await page.fill('#study-env-steps', String(steps));
  await page.fill('#study-eval-laps', String(laps));
}

// A create refused by the server: its message beside the form, naming `field`, and the input
// `input` marked.
async function refused(page, form, field, input) {
  await setForm(page, form);
  await page.click('#study-form button[type=submit]');
  await page.waitForFunction(() => document.getElementById('study-error').textContent.length > 0);
  const message = await text(page, '#study-error');
  console.log('study refused:', message.slice(0, 160));
  check(message.includes(field), `the refusal does not name ${field}: ${message}`);
  check(await page.$eval(`#${input}`, (e) => e.classList.contains('invalid')), `#${input} is not marked invalid`);
  return message;
}

async function checkStudies(page) {
  const t0 = Date.now();
  const api = (path, init) => page.evaluate(([p, i]) => fetch(p, i).then((r) => r.json()), [path, init]);
  await page.evaluate(() => { location.hash = '#/studies'; });
  await page.waitForFunction(() => /no studies yet/.test(document.getElementById('studies').textContent) &&
    document.querySelectorAll('#study-surfaces input').length === 3);
  const methods = await page.$$eval('#study-methods input', (cs) => cs.map((c) => c.value));
  check(methods.join(' ') === 'plan mlt-tgrl mlt-tgrl-tuned mlt-rl cl-tgrl cl-rl cai2020 mlt-tgrl-no-end-reward mlt-tgrl-no-aas nmpc classical',
    `the form's methods: ${methods}`);

  // Refused: no method ticked (INVALID_ARGUMENT, a field violation), an unknown track
  // (NOT_FOUND, named in the message). No study is made.
  const none = await refused(page, {methods: [], tracks: 'hairpin'}, 'study.spec.methods', 'study-methods');
  check(/INVALID_ARGUMENT/.test(none) && /0 given/.test(none), `the no-method refusal: ${none}`);
  const unknown = await refused(page, {methods: ['plan'], tracks: 'nowhere'}, 'study.spec.tracks[0].track', 'study-tracks');
  check(/unknown track 'nowhere'/.test(unknown) && /NOT_FOUND/.test(unknown), `the unknown-track refusal: ${unknown}`);
  check(!(await page.$eval('#study-methods', (e) => e.classList.contains('invalid'))), 'the old mark on the methods stays');
  check((await api('/api/studies')).studies.length === 0, 'a refused study was made');

  // A small study through the form: the page goes to it and follows it to the end.
  await setForm(page, {methods: ['plan', 'classical', 'cl-rl'], tracks: 'hairpin', surfaces: ['gravel'], seeds: 2, steps: 2000,
    laps: 2, name: 'dashboard test'});
  await page.click('#study-form button[type=submit]');
  await page.waitForFunction(() => /^#\/studies\/\d+$/.test(location.hash), null, {timeout: 10000});
  const name = (await page.evaluate(() => location.hash)).slice(2);
  check((await text(page, '#study-error')) === '', 'the old refusal is still shown');
  await page.waitForFunction(() => document.querySelectorAll('#study-cells tbody tr[data-cell]').length === 4, null, {timeout: 10000});
  const firstStates = (await rowsOf(page, 'study-cells')).map((r) => r[5].split(' ')[0]);
  await page.waitForFunction(() => /succeeded, .*4\/4 cells done/.test(document.getElementById('study-detail').innerText.replace(/\s+/g, ' ')),
    null, {timeout: 60000}).catch(async (e) => {
    throw new Error(`${e.message}\nthe study page: ${await text(page, '#study-detail')}\n${await text(page, '#study-cells')}`);
  });
  const refreshes = Number(await page.$eval('#study-cells', (t) => t.dataset.refreshes));
  const detail = await text(page, '#study-detail');
  console.log(`${name}: ${detail} (cells first ${firstStates.join(', ')}; ${refreshes} renders)`);
  check(refreshes >= 2, `the study page did not refresh while it ran (${refreshes} renders)`);
  check(/^Study \d+: dashboard test$/.test(await text(page, '#study-title')), `the title: ${await text(page, '#study-title')}`);
  check(/4 succeeded/.test(detail) && /plan, cl-rl, classical · 2000 env steps per train cell · 2 evaluation laps per cell, friction and mass ±10 % per lap/.test(detail),
    `the study's detail: ${detail}`);
  check(!(await page.$('#study-detail button[data-action="cancel"]')) && !(await page.$('#study-detail button[data-action="resume"]')),
    'a study whose cells all succeeded offers cancel or resume');
  check(await page.$eval('#study-reeval-randomisation', (i) => i.value) === '10', 'the re-evaluate input shows the study\'s plant (±10 %)');

  const study = await api(`/api/${name}`);
  check(study.cells.length === 4 && study.state === 'STUDY_STATE_SUCCEEDED', `GetStudy: ${JSON.stringify(study).slice(0, 300)}`);
  // The cells table, row by row against GetStudy.
  const rows = await rowsOf(page, 'study-cells');
  console.log('cells:', JSON.stringify(rows.map((r) => r.slice(1, 13).join(' '))));
  study.cells.forEach((c, i) => {
    const s = c.statistics;
    const done = s.completed_laps > 0;
    const want = [String(i + 1), c.method, 'hairpin', 'gravel', c.seed ? String(c.seed) : '–', 'succeeded',
      `${s.completed_laps}/${s.laps}`, done ? fmt(s.lap_time_min_s, 3) : '–', done ? fmt(s.lap_time_avg_s, 3) : '–',
      fmt(s.sideslip_max_deg, 1), fmt(s.offset_avg_m, 2), c.train_run ? String(c.env_steps) : '–',
      c.train_run ? fmt(c.train_time_s, 1) : '–'];
    check(JSON.stringify(rows[i].slice(0, 13)) === JSON.stringify(want),
      `cell ${i + 1}: the table reads ${JSON.stringify(rows[i])}, GetStudy ${JSON.stringify(want)}`);
    check(c.state === 'STUDY_CELL_STATE_SUCCEEDED' && c.laps.length === (c.method === 'plan' ? 1 : 2), `cell ${i + 1}: ${JSON.stringify(c)}`);
  });
  check(study.cells.filter((c) => c.method === 'cl-rl').every((c) => c.env_steps >= 2000 && c.train_run),
    'the cl-rl cells did not train their budget');
  const links = await page.$$eval('#study-cells tbody tr', (trs) => trs.map((tr) => ({
    train: (tr.querySelector('td.train-run a') || {}).hash || '', eval: (tr.querySelector('td.eval-run a') || {}).hash || '',
    laps: (tr.querySelector('td.laps a') || {}).hash || ''})));
  study.cells.forEach((c, i) => {
    const laps = `#/${c.laps[0]}${c.laps.length > 1 ? `?with=${c.laps.slice(1).join(',')}` : ''}`;
    check(links[i].train === (c.train_run ? `#/${c.train_run}` : '') && links[i].eval === `#/${c.evaluate_run}` &&
      links[i].laps === laps, `cell ${i + 1}'s links: ${JSON.stringify(links[i])} (laps ${laps})`);
  });

  // The results table: one row per method in the paper's order, mean ± sd over the seeds.
  const summary = await rowsOf(page, 'study-summary');
  console.log('results:', JSON.stringify(summary.map((r) => r.join(' | '))));
  check(summary.map((r) => r[2]).join(' ') === 'plan cl-rl classical', `the results' methods: ${summary.map((r) => r[2])}`);
  for (const r of summary) {
    const cells = study.cells.filter((c) => c.method === r[2]).map((c) => c.statistics);
    const lapped = cells.filter((s) => s.completed_laps > 0);
    const few = lapped.length && lapped.length < cells.length ? ` (${lapped.length})` : '';
    const want = ['hairpin', 'gravel', r[2], `${cells.length} of ${cells.length}`,
      spread(cells.map((s) => s.completion_rate), 2), spread(lapped.map((s) => s.lap_time_min_s), 3) + few,
      spread(lapped.map((s) => s.lap_time_avg_s), 3) + few, spread(cells.map((s) => s.sideslip_max_deg), 1),
      spread(cells.map((s) => s.offset_avg_m), 2)];
    check(JSON.stringify(r) === JSON.stringify(want), `the ${r[2]} row reads ${JSON.stringify(r)}, not ${JSON.stringify(want)}`);
  }
  check(/ ± /.test(summary[1].join(' ')), `the two cl-rl seeds show no spread: ${summary[1]}`);
  const [download] = await Promise.all([page.waitForEvent('download', {timeout: 10000}), page.click('#study-summary-csv')]);
  const csv = fs.readFileSync(await download.path(), 'utf8').trim().split('\n');
  check(download.suggestedFilename() === `study_${bare(name)}_results.csv` && csv.length === 4 &&
    csv[0].startsWith('track,surface,method,n,cells,completion mean,completion sd,') && csv[2].startsWith('hairpin,gravel,cl-rl,2,2,'),
    `the results CSV ${download.suggestedFilename()}: ${csv.slice(0, 3)}`);

  // The reference plan, and the list's row (by its 5 s refresh).
  const refs = await rowsOf(page, 'study-references');
  const ref = study.references[0];
  check(refs.length === 1 && refs[0].join(' ') === `hairpin gravel ${ref.job} ${ref.plan} 1`, `the references: ${JSON.stringify(refs)}`);
  await page.waitForFunction((n) => {
    const tr = document.querySelector(`#studies tr[data-study="${n}"]`);
    return tr && /succeeded/.test(tr.innerText);
  }, name, {timeout: 8000});
  const listRow = await text(page, `#studies tr[data-study="${name}"]`);
  console.log('studies list:', listRow);
  check(new RegExp(`^${bare(name)} dashboard test succeeded 4/4 plan, cl-rl, classical · hairpin · gravel study-${bare(name)} `).test(listRow),
    `the list's row: ${listRow}`);

  // The links: the classical cell's laps open the track view; a cl-rl cell's train run its scalars.
  const classical = study.cells.findIndex((c) => c.method === 'classical');
  await page.click(`#study-cells tr[data-cell="${classical}"] td.laps a`);
  await page.waitForFunction((n) => new RegExp(`^Lap ${n}: hairpin on gravel, classical`).test(document.getElementById('map-title').textContent),
    bare(study.cells[classical].laps[0]), {timeout: 15000});
  console.log('cell laps link:', await page.evaluate(() => location.hash), '->', await text(page, '#map-title'));
  await page.goBack();
  await page.waitForFunction((n) => location.hash === `#/${n}`, name);
  const trained = study.cells.find((c) => c.method === 'cl-rl');
  await page.click(`#study-cells a[href="#/${trained.train_run}"]`);
  await page.waitForFunction((r) => document.getElementById('scalars-title').textContent.includes(r) &&
    document.querySelector('#scalar-episode_return'), trained.train_run, {timeout: 15000});

  // Re-evaluated on a plant varied by ±20 %: the page shows it running, then the new plant; each
  // cell but the plan has a new evaluation run, the trained cells the same train run.
  await page.goBack();
  await page.waitForFunction((n) => location.hash === `#/${n}` && document.querySelector('#study-reeval-randomisation'), name);
  await page.fill('#study-reeval-randomisation', '20');
  await page.click('#study-detail button[data-action="reevaluate"]');
  await page.waitForFunction(() => /friction and mass ±20 % per lap/.test(document.getElementById('study-detail').innerText) &&
    /4 succeeded/.test(document.getElementById('study-detail').innerText), null, {timeout: 60000});
  const again = await api(`/api/${name}`);
  study.cells.forEach((c, i) => {
    const d = again.cells[i];
    check(c.method === 'plan' ? d.evaluate_run === c.evaluate_run : d.evaluate_run !== c.evaluate_run,
      `re-evaluated cell ${i + 1} (${c.method}): evaluation ${c.evaluate_run} -> ${d.evaluate_run}`);
    check(d.train_run === c.train_run && d.env_steps === c.env_steps, `re-evaluated cell ${i + 1} trained again`);
  });
  console.log(`${name} re-evaluated:`, await text(page, '#study-detail'));

  // A long study: its training cell's progress and job, cancel, resume from its checkpoint.
  const long = await api('/api/studies', {method: 'POST', headers: {'Content-Type': 'application/json'},
    body: JSON.stringify({display_name: 'long', methods: ['cl-rl'], tracks: [{track: {track: 'tracks/hairpin'}}],
      train_env_steps: 10000000, eval_laps: 1})});
  check(/^studies\/\d+$/.test(long.name), `POST /api/studies: ${JSON.stringify(long).slice(0, 300)}`);
  await page.evaluate((n) => { location.hash = `#/${n}`; }, long.name);
  const cellState = () => text(page, '#study-cells tr[data-cell="0"] td.cell-state');
  await page.waitForFunction(() => {
    const td = document.querySelector('#study-cells tr[data-cell="0"] td.cell-state');
    return td && /^training .*\d+% jobs\/\d+$/.test(td.innerText.replace(/\s+/g, ' ').trim());
  }, null, {timeout: 15000});
  console.log(`${long.name} cell:`, await cellState());
  await page.click('#study-detail button[data-action="cancel"]');
  await page.waitForFunction(() => /cancelled/.test(document.getElementById('study-detail').innerText) &&
    document.querySelector('#study-detail button[data-action="resume"]'), null, {timeout: 10000});
  check(/^cancelled/.test(await cellState()), `the cancelled study's cell: ${await cellState()}`);
  const job = (await api(`/api/${long.name}`)).cells[0].jobs[0];
  for (let i = 0; i < 100 && /QUEUED|RUNNING/.test((await api(`/api/${job}`)).state); i++) await page.waitForTimeout(100);
  await page.click('#study-detail button[data-action="resume"]');
  await page.waitForFunction(() => /running/.test(document.getElementById('study-detail').innerText) &&
    document.querySelectorAll('#study-cells tr[data-cell="0"] td.jobs a').length === 2, null, {timeout: 10000});
  console.log(`${long.name} resumed:`, await text(page, '#study-detail'));
  await page.click('#study-detail button[data-action="cancel"]');
  await page.waitForFunction(() => /cancelled/.test(document.getElementById('study-detail').innerText), null, {timeout: 10000});
  // A cancel from a page that still showed it running (another tab cancelled it): the refusal.
  await page.evaluate(() => studies.act('cancel'));
  await page.waitForFunction(() => document.getElementById('study-action-error').textContent.length > 0);
  const refusal = await text(page, '#study-action-error');
  check(refusal === `${long.name} is not running`, `a second cancel: ${refusal}`);
  console.log(`studies: ok in ${((Date.now() - t0) / 1000).toFixed(1)} s`);
}

module.exports = {checkStudies};
