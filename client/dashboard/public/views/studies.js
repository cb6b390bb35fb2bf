// Studies (StudyService): the list (#/studies) with the "new study" form, and one study
// (#/studies/4): its progress, its reference plans, the results table per method x track x
// surface (the paper's table: the mean, ± the sample standard deviation, over the seeds whose
// cell succeeded, as driftlab.report's table.md), and every cell with its state, the running
// job's progress, its statistics and links to its runs, laps and jobs. A running study's page
// refreshes every second, the list every 5 s. Cancel and Resume call CancelStudy and
// ResumeStudy.
'use strict';

// The methods in the table's order (driftlab.report.METHOD_ORDER), and whether each trains
// (one cell per seed) or is deterministic (one cell, seed 0).
const STUDY_METHODS = [['plan', false], ['mlt-tgrl', true], ['mlt-tgrl-tuned', true], ['mlt-rl', true], ['cl-tgrl', true], ['cl-rl', true],
  ['cai2020', true], ['mlt-tgrl-no-end-reward', true], ['mlt-tgrl-no-aas', true], ['nmpc', false], ['classical', false]];
const studyState = (s) => enumName(s, 'STUDY_STATE_');
const cellState = (s) => enumName(s, 'STUDY_CELL_STATE_');
// A cell's state as the job-state colours show it.
const CELL_CLASS = {pending: 'queued', training: 'running', evaluating: 'running'};

// The cells a spec makes (ListStudies leaves the cells out): per track and surface, one per
// deterministic method and one per seed of each training method (server/studies.cc).
function studyCellCount(spec) {
  const trains = new Map(STUDY_METHODS);
  const perSeed = spec.methods.filter((m) => trains.get(m) !== false).length;
  const once = spec.methods.length - perSeed;
  const surfaces = Math.max(1, spec.surfaces.length);
  return spec.tracks.reduce((n, t) => n + surfaces * (once + perSeed * (t.seeds || 1)), 0);
}

// {mean, sd, n} of values: sd (n - 1 in the denominator) only with two or more.
function meanSd(values) {
  const n = values.length;
  if (!n) return {mean: null, sd: null, n};
  const mean = values.reduce((a, b) => a + b, 0) / n;
  const sd = n >= 2 ? Math.sqrt(values.reduce((a, v) => a + (v - mean) ** 2, 0) / (n - 1)) : null;
  return {mean, sd, n};
}
// "12.34 ± 0.56", "12.34" for one value, "–" for none.
const spreadText = (m, d) => (m.mean === null ? '–' : m.sd === null ? fmt(m.mean, d) : `${fmt(m.mean, d)} ± ${fmt(m.sd, d)}`);

// One row per (track, surface, method): tracks and surfaces in the cells' order (the study's run
// order), methods in STUDY_METHODS's. Each statistic over the cells that succeeded, lap times
// over those with a completed lap (lapN of them).
function studySummary(cells) {
  const order = new Map();
  const groups = new Map();
  const methodRank = (m) => {
    const i = STUDY_METHODS.findIndex(([name]) => name === m);
    return i < 0 ? STUDY_METHODS.length : i;
  };
  for (const c of cells) {
    const ts = `${c.track}\n${c.surface}`;
    if (!order.has(ts)) order.set(ts, order.size);
    const key = `${ts}\n${c.method}`;
    if (!groups.has(key)) groups.set(key, {track: c.track, surface: c.surface, method: c.method, cells: []});
    groups.get(key).cells.push(c);
  }
  const rows = [...groups.values()].sort((a, b) =>
    order.get(`${a.track}\n${a.surface}`) - order.get(`${b.track}\n${b.surface}`) || methodRank(a.method) - methodRank(b.method));
  return rows.map((g) => {
    const ok = g.cells.filter((c) => cellState(c.state) === 'succeeded' && c.statistics).map((c) => c.statistics);
    const lapped = ok.filter((s) => s.completed_laps > 0);
    const of = (list, k) => meanSd(list.map((s) => s[k]));
    return {...g, n: ok.length, total: g.cells.length, completion: of(ok, 'completion_rate'),
      lapMin: of(lapped, 'lap_time_min_s'), lapAvg: of(lapped, 'lap_time_avg_s'),
      sideslipMax: of(ok, 'sideslip_max_deg'), offsetAvg: of(ok, 'offset_avg_m')};
  });
}

const studies = {
  shown: null,     // The study on the study page ("studies/4").
  study: null,     // Its last GetStudy.
  loading: 0,      // Bumped per show: late answers for an older one are dropped.
  timer: null,     // The running study's refresh.

  init() {
    $('study-methods').innerHTML = STUDY_METHODS.map(([m, trains]) =>
      `<label title="${trains ? 'trained: one cell per seed' : 'not trained: one cell'}"><input type="checkbox" value="${m}"> ${m}</label>`).join(' ');
    $('study-form').addEventListener('submit', (e) => { e.preventDefault(); this.create(); });
    $('study-panel').addEventListener('click', (e) => {
      const b = e.target.closest('button[data-action]');
      if (b) this.act(b.dataset.action);
    });
    $('study-summary-csv').addEventListener('click', () => this.downloadSummary());
    $('studies').addEventListener('click', (e) => {
      const tr = e.target.closest('tr[data-study]');
      if (tr && !e.target.closest('a')) router.go(`#/${tr.dataset.study}`);
    });
    this.refreshList();
    setInterval(() => this.refreshList(), 5000);
  },

  // The surfaces of the server (views' loadSurfaces), as the form's boxes.
  listSurfaces(list) {
    $('study-surfaces').innerHTML = list.map((s) =>
      `<label title="${esc(s.description)}"><input type="checkbox" value="${esc(s.name)}"> ${esc(id(s.name))}</label>`).join(' ');
  },

  async refreshList() {
    let r;
    try { r = await api('/api/studies?page_size=50'); } catch (err) { $('studies-error').textContent = err.message; return; }
    $('studies-error').textContent = '';
    const rows = r.studies.map((s) => {
      const st = studyState(s.state);
      const total = s.cells_total || studyCellCount(s.spec);  // Studies made before cells_total.
      const what = `${s.spec.methods.join(', ')} · ${s.spec.tracks.map((t) => id(t.track.track) || t.track.csv_name || 'upload').join(', ')}` +
          ` · ${(s.spec.surfaces.length ? s.spec.surfaces : ['tarmac']).map(id).join(', ')}`;
      return `<tr data-study="${esc(s.name)}" class="${s.name === this.shown ? 'selected' : ''}">
        <td><a href="#/${esc(s.name)}">${esc(id(s.name))}</a></td><td>${esc(s.display_name)}</td>
        <td class="state-${st}">${st}</td>
        <td><span class="bar"><span style="width:${total ? Math.round((100 * s.cells_done) / total) : 0}%"></span></span>
          <span class="cells">${s.cells_done}/${total}</span></td>
        <td>${esc(what)}</td><td title="${esc(s.principal)}">${esc(id(s.experiment))}</td>
        <td title="${s.create_time ? esc(new Date(seconds(s.create_time) * 1000).toLocaleString()) : ''}">${clock(s.create_time)}</td></tr>`;
    }).join('') || '<tr class="empty"><td colspan="7">no studies yet</td></tr>';
    const body = $('studies').tBodies[0];
    if (body.dataset.html !== rows) { body.innerHTML = rows; body.dataset.html = rows; }
    $('studies').dataset.refreshes = String(Number($('studies').dataset.refreshes || 0) + 1);
  },

  // The StudySpec and display_name of the form (POST /api/studies), and the request field each
  // input sets. Blank inputs are left to the server's defaults.
  fromForm() {
    const fields = {'study.display_name': 'study-name', 'study.spec.methods': 'study-methods',
      'study.spec.tracks': 'study-tracks', 'study.spec.tracks.seeds': 'study-seeds', 'study.spec.surfaces': 'study-surfaces',
      'study.spec.train_env_steps': 'study-env-steps', 'study.spec.eval_laps': 'study-eval-laps'};
    const body = {request_id: newRequestId(), display_name: $('study-name').value.trim()};
    body.methods = [...document.querySelectorAll('#study-methods input:checked')].map((c) => c.value);
    const seeds = $('study-seeds').value.trim();
    // "hairpin, senato:3": a track's own seeds after a colon, as driftctl study run --tracks.
    body.tracks = $('study-tracks').value.split(',').map((t) => t.trim()).filter(Boolean).map((t) => {
      const [name, own] = t.split(':');
      const track = {track: {track: name.includes('/') ? name : `tracks/${name}`}};
      const n = own !== undefined ? own : seeds;
      if (n !== '') track.seeds = Number(n);
      return track;
    });
    body.surfaces = [...document.querySelectorAll('#study-surfaces input:checked')].map((c) => c.value);
    const steps = $('study-env-steps').value.trim();
    if (steps !== '') body.train_env_steps = Number(steps);
    const laps = $('study-eval-laps').value.trim();
    if (laps !== '') body.eval_laps = Number(laps);
    return {body, fields};
  },

  async create() {
    clearRefusal('study-form', 'study-error');
    const {body, fields} = this.fromForm();
    try {
      const study = await api('/api/studies', {method: 'POST', headers: {'Content-Type': 'application/json'},
        body: JSON.stringify(body)});
      this.refreshList();
      router.go(`#/${study.name}`);
    } catch (err) {
      showRefusal('study-error', err, fields);
    }
  },

  // Shows the study `name` on the study page; refreshed every second while it runs.
  async show(name) {
    const mine = ++this.loading;
    if (this.shown !== name) {
      this.shown = name;
      this.study = null;
      $('study-title').textContent = `Study ${id(name)}`;
      $('study-detail').textContent = 'loading…';
      delete $('study-detail').dataset.html;
      $('study-action-error').textContent = '';
      for (const t of ['study-references', 'study-summary', 'study-cells']) $(t).tBodies[0].innerHTML = '';
    }
    document.querySelectorAll('#studies tr[data-study]').forEach((tr) => tr.classList.toggle('selected', tr.dataset.study === name));
    clearTimeout(this.timer);
    let study;
    try {
      study = await api(`/api/${name}`);
    } catch (err) {
      if (mine !== this.loading) return;
      $('study-detail').innerHTML = `<span class="error">${esc(err.message)}</span>`;
      delete $('study-detail').dataset.html;
      if (err.code !== 5) this.timer = setTimeout(() => this.show(name), 2000);  // Not NOT_FOUND: again.
      return;
    }
    if (mine !== this.loading) return;
    this.study = study;
    this.render(study);
    if (studyState(study.state) === 'running') this.timer = setTimeout(() => this.show(name), 1000);
  },

  render(s) {
    const st = studyState(s.state);
    const cells = s.cells;
    const counts = {};
    for (const c of cells) counts[cellState(c.state)] = (counts[cellState(c.state)] || 0) + 1;
    const start = seconds(s.create_time), end = seconds(s.end_time);
    const unfinished = cells.some((c) => cellState(c.state) !== 'succeeded');
    $('study-title').textContent = `Study ${id(s.name)}${s.display_name ? `: ${s.display_name}` : ''}`;
    let html = `<div><b>${esc(s.name)}</b> <span class="state-${st}">${st}</span>, ` +
        `<span class="bar"><span style="width:${cells.length ? Math.round((100 * s.cells_done) / cells.length) : 0}%"></span></span> ` +
        `<span class="cells-done">${s.cells_done}/${cells.length} cells done</span> ` +
        `(${Object.entries(counts).map(([k, n]) => `${n} ${k}`).join(', ')}), ${esc(s.experiment)}` +
        `${s.principal ? `, by <span class="principal">${esc(s.principal)}</span>` : ''}, created ${clock(s.create_time)}` +
        `${end ? `, took ${fmt(end - start, 1)} s` : ''}`;
    const spec = s.spec;
    if (st === 'running') html += ' <button type="button" data-action="cancel">cancel</button>';
    else if (unfinished) html += ' <button type="button" data-action="resume" title="run the cells that did not succeed again">resume</button>';
    if (st !== 'running' && cells.some((c) => c.method !== 'plan' && cellState(c.state) === 'succeeded')) {
      html += ` <label title="each evaluation lap's friction and mass within ± this, drawn from the lap's seed">plant ± ` +
          `<input type="number" id="study-reeval-randomisation" min="0" max="50" step="1" value="${fmt(100 * (spec.eval_randomisation || 0), 0)}"> %</label>` +
          ' <button type="button" data-action="reevaluate" title="evaluate the succeeded cells again on this plant, training kept">re-evaluate</button>';
    }
    html += '</div>';
    const budget = spec.budget === 'train_env_steps' ? `${spec.train_env_steps} env steps per train cell`
      : spec.budget === 'train_time_s' ? `${fmt(spec.train_time_s, 0)} s of training per train cell` : 'no training';
    html += `<div class="spec">${esc(spec.methods.join(', '))} · ${budget} · ` +
        `${spec.eval_laps || 10} evaluation lap${spec.eval_laps === 1 ? '' : 's'} per cell, ` +
        `${spec.eval_randomisation ? `friction and mass ±${fmt(100 * spec.eval_randomisation, 0)} % per lap` : 'nominal plant'}</div>`;
    if ($('study-detail').dataset.html !== html) { $('study-detail').innerHTML = html; $('study-detail').dataset.html = html; }

    const link = (name, text) => (name ? `<a href="#/${esc(name)}">${esc(text || name)}</a>` : '');
    setRows('study-references', s.references.map((r) => `<tr><td>${esc(r.track)}</td><td>${esc(id(r.surface))}</td>
      <td>${link(r.job)}</td><td>${r.plan ? link(r.plan) : r.error ? `<span class="error">${esc(r.error.message)}</span>` : 'planning…'}</td>
      <td>${r.attempts}</td></tr>`), 5, 'no reference plans (no method tracks a plan)');

    setRows('study-summary', studySummary(cells).map((r) => `<tr data-method="${esc(r.method)}"><td>${esc(r.track)}</td>
      <td>${esc(id(r.surface))}</td><td>${esc(r.method)}</td><td>${r.n} of ${r.total}</td>
      <td>${spreadText(r.completion, 2)}</td>
      <td>${spreadText(r.lapMin, 3)}${r.lapMin.n && r.lapMin.n < r.n ? ` (${r.lapMin.n})` : ''}</td>
      <td>${spreadText(r.lapAvg, 3)}${r.lapAvg.n && r.lapAvg.n < r.n ? ` (${r.lapAvg.n})` : ''}</td>
      <td>${spreadText(r.sideslipMax, 1)}</td><td>${spreadText(r.offsetAvg, 2)}</td></tr>`), 9, 'no cells');

    setRows('study-cells', cells.map((c, i) => {
      const cs = cellState(c.state);
      const t = c.statistics;
      const ok = cs === 'succeeded' && t;
      const job = c.jobs.length ? c.jobs[c.jobs.length - 1] : '';
      let state = `<span class="state-${CELL_CLASS[cs] || cs}">${cs}</span>`;
      if (cs === 'training' || cs === 'evaluating') {
        state += ` <span class="bar"><span style="width:${Math.round(100 * c.progress)}%"></span></span>` +
            ` <span class="progress">${Math.round(100 * c.progress)}%</span> ${link(job)}`;
      }
      if (c.error) state += ` <span class="error" title="${esc(c.error.message)}">${esc(c.error.message)}</span>`;
      const laps = c.laps.length ? link(`${c.laps[0]}${c.laps.length > 1 ? `?with=${c.laps.slice(1, 8).join(',')}` : ''}`,
        `${c.laps.length} lap${c.laps.length > 1 ? 's' : ''}`) : '';
      return `<tr data-cell="${i}"><td>${i + 1}</td><td>${esc(c.method)}</td><td>${esc(c.track)}</td><td>${esc(id(c.surface))}</td>
        <td>${c.seed || '–'}</td><td class="cell-state">${state}</td>
        <td>${ok ? `${t.completed_laps}/${t.laps}` : '–'}</td>
        <td>${ok && t.completed_laps ? fmt(t.lap_time_min_s, 3) : '–'}</td><td>${ok && t.completed_laps ? fmt(t.lap_time_avg_s, 3) : '–'}</td>
        <td>${ok ? fmt(t.sideslip_max_deg, 1) : '–'}</td><td>${ok ? fmt(t.offset_avg_m, 2) : '–'}</td>
        <td>${c.env_steps || (c.train_run ? 0 : '–')}</td><td>${c.train_run ? fmt(c.train_time_s, 1) : '–'}</td>
        <td class="train-run">${link(c.train_run)}</td><td class="eval-run">${link(c.evaluate_run)}</td>
        <td class="laps">${laps}</td><td class="jobs">${c.jobs.map((j) => link(j, id(j))).join(' ')}</td></tr>`;
    }), 17, 'no cells');
    $('study-cells').dataset.refreshes = String(Number($('study-cells').dataset.refreshes || 0) + 1);
  },

  // Cancel, resume or re-evaluate (on the plant the page's input gives) the study shown; the
  // page shows its answer, or the refusal.
  async act(action) {
    const name = this.shown;
    $('study-action-error').textContent = '';
    const init = {method: 'POST'};
    if (action === 'reevaluate') {
      const percent = Number($('study-reeval-randomisation').value);
      init.headers = {'Content-Type': 'application/json'};
      init.body = JSON.stringify({eval_randomisation: percent / 100});
    }
    try {
      await api(`/api/${name}/${action}`, init);
    } catch (err) {
      $('study-action-error').textContent = err.message;
      return;
    }
    this.refreshList();
    if (name === this.shown) this.show(name);
  },

  // The results table as CSV: one row per method x track x surface, mean and sd columns.
  downloadSummary() {
    if (!this.study) return;
    const rows = studySummary(this.study.cells);
    const stats = [['completion', 'completion'], ['lap_time_min_s', 'lapMin'], ['lap_time_avg_s', 'lapAvg'],
      ['sideslip_max_deg', 'sideslipMax'], ['offset_avg_m', 'offsetAvg']];
    const columns = [['track', rows.map((r) => r.track)], ['surface', rows.map((r) => id(r.surface))],
      ['method', rows.map((r) => r.method)], ['n', rows.map((r) => r.n)], ['cells', rows.map((r) => r.total)],
      ...stats.flatMap(([name, k]) => [[`${name} mean`, rows.map((r) => r[k].mean)], [`${name} sd`, rows.map((r) => r[k].sd)]])];
    download(URL.createObjectURL(new Blob([csvText(columns)], {type: 'text/csv'})), `study_${id(this.study.name)}_results.csv`);
  },
};

// Fills a table's body with rows (the HTML of each), or one row saying `empty`; untouched when
// the same.
function setRows(table, rows, columns, empty) {
  const html = rows.join('') || `<tr class="empty"><td colspan="${columns}">${esc(empty)}</td></tr>`;
  const body = $(table).tBodies[0];
  if (body.dataset.html !== html) { body.innerHTML = html; body.dataset.html = html; }
}
