// The dashboard page: jobs (live, submit and cancel), a job's curves (live, smoothed, with the
// curriculum stages and the evaluation laps), the track map of a plan or lap coloured by speed
// with its sideslip and offset, the laps table and run comparison, and studies (views/studies.js).
// Data comes from the bridge (server.js), whose URLs are /api/ + a resource name ("jobs/3" ->
// /api/jobs/3); charts are uPlot.
'use strict';

// Slurm's reason for a state, when it gives one (squeue says "None" when it has none).
const slurmReason = (e) => (e.slurm_reason && e.slurm_reason !== 'None' ? e.slurm_reason : '');

// Where a job runs, for the jobs table: "local", "slurm 1234 RUNNING node1",
// "slurm 1234 PENDING (Priority)", "slurm" before sbatch; '' when the server does not say.
function executionText(e) {
  if (!e || !e.executor) return '';
  if (e.executor === 'local' || !e.slurm_job_id) return e.executor;
  const reason = slurmReason(e);
  return [e.executor, e.slurm_job_id, e.slurm_state || '–', reason ? `(${reason})` : '', e.node]
      .filter(Boolean).join(' ');
}

// Where a job runs, in full: "local on HOST", "slurm batch job 1234 (RUNNING) on node1, attempt
// 1, last heartbeat 3 s ago", "slurm batch job 1235 (PENDING: Priority), attempt 2".
function executionDetail(e) {
  if (!e || !e.executor) return '';
  if (e.executor === 'local') return e.node ? `local on ${e.node}` : 'local';
  const reason = slurmReason(e);
  let s = e.slurm_job_id ? `${e.executor} batch job ${e.slurm_job_id} (${e.slurm_state || '–'}${reason ? `: ${reason}` : ''})`
    : `${e.executor}, not submitted yet`;
  if (e.node) s += ` on ${e.node}`;
  if (e.attempt) s += `, attempt ${e.attempt}`;
  if (seconds(e.last_heartbeat_time)) s += `, last heartbeat ${ago(e.last_heartbeat_time)}`;
  return s;
}

// ----- jobs -----------------------------------------------------------------------------------

let jobsByName = {};
let jobOrder = [];
let selectedJob = null;   // "jobs/3"
let selectedSpec = null;  // Its JobSpec (from GetJob: list and watch events carry none).
let selectedSurface = '';  // Its run's surface ("surfaces/gravel"; the spec may leave it to the default).

function renderJobs(jobs) {
  jobsByName = {};
  jobOrder = jobs.map((j) => j.name);
  const rows = jobs.map((j) => {
    jobsByName[j.name] = j;
    const st = stateName(j.state);
    return `<tr data-job="${esc(j.name)}" class="${j.name === selectedJob ? 'selected' : ''}">
      <td>${esc(id(j.name))}</td><td>${kindName(j.kind)}</td><td class="state-${st}">${st}</td>
      <td><span class="executor" title="${esc(executionDetail(j.execution))}">${esc(executionText(j.execution))}</span></td>
      <td><span class="bar"><span style="width:${Math.round(100 * j.progress)}%"></span></span></td>
      <td><span class="progress-text" title="${esc(j.progress_text)}">${esc(j.progress_text)}</span></td><td>${clock(j.create_time)}</td></tr>`;
  });
  $('jobs').tBodies[0].innerHTML = rows.join('') || '<tr class="empty"><td colspan="7">no jobs yet</td></tr>';
  if (selectedJob && jobsByName[selectedJob]) renderJobDetail(jobsByName[selectedJob]);
}

function connectEvents() {
  const es = new EventSource('/api/events');
  es.addEventListener('jobs', (e) => {
    $('connection').className = 'badge';
    $('connection').title = '';
    renderJobs(JSON.parse(e.data));
  });
  es.addEventListener('failure', (e) => {
    const body = JSON.parse(e.data);
    $('connection').className = 'badge down';
    $('connection').title = `${codeName(body.code)}: ${body.error}${body.hint ? ` (${body.hint})` : ''}`;
  });
  es.onerror = () => { $('connection').className = 'badge down'; };
}

$('jobs').addEventListener('click', (e) => {
  const tr = e.target.closest('tr[data-job]');
  if (tr) router.go(`#/${tr.dataset.job}`);
});

// ----- the submit form ------------------------------------------------------------------------

// The form's settings, by kind: [input id, field of the kind's spec, parse]. A field is sent only
// when the user filled it in (the API's `optional`: unset is the default, zero is zero).
const SETTINGS = {
  plan: [['submit-ds', 'ds_m'], ['submit-mu', 'mu'], ['submit-max-speed', 'max_speed_mps'],
    ['submit-margin', 'boundary_margin_m']],
  train: [['submit-episodes', 'episodes'], ['submit-stage2', 'stage2_episode'], ['submit-stage3', 'stage3_episode'],
    ['submit-seed', 'seed']],
  evaluate: [['submit-laps', 'laps'], ['submit-seed', 'seed']],
};

function showKindFields() {
  const kind = $('submit-kind').value;
  document.querySelectorAll('#submit-form [data-kinds]').forEach((el) => {
    el.hidden = !el.dataset.kinds.split(' ').includes(kind);
  });
}
$('submit-kind').addEventListener('change', showKindFields);

// The Job to create from the form, and the request field each input sets ("job.spec.plan.ds_m").
function jobFromForm() {
  const kind = $('submit-kind').value;
  const fields = {};
  const spec = {};
  const track = $('submit-track').value.trim();
  if (track) spec.track = {track: track.includes('/') ? track : `tracks/${track}`};
  fields[`job.spec.${kind}.track`] = 'submit-track';
  for (const [input, field] of SETTINGS[kind]) {
    const text = $(input).value.trim();
    if (text !== '') spec[field] = Number(text);
    fields[`job.spec.${kind}.${field}`] = input;
  }
  if (kind === 'train') {
    spec.preset = presetEnum($('submit-preset').value);
    fields['job.spec.train.preset'] = 'submit-preset';
  }
  if (kind === 'evaluate') {
    const policy = $('submit-policy').value.trim();
    if (policy) spec.policy_run = policy.includes('/') ? policy : `runs/${policy}`;
    else spec.classical = true;
    spec.centreline = $('submit-centreline').checked;
    fields['job.spec.evaluate.policy_run'] = 'submit-policy';
  }
  const surface = $('submit-surface').value;
  if (surface) spec.surface = surface;
  fields[`job.spec.${kind}.surface`] = 'submit-surface';
  if (kind === 'evaluate' && $('submit-allow-mismatch').checked) spec.allow_surface_mismatch = true;
  const job = {spec: {[kind]: spec}, request_id: newRequestId()};
  const experiment = $('submit-experiment').value.trim();
  if (experiment) job.experiment = experiment.includes('/') ? experiment : `experiments/${experiment}`;
  fields['job.experiment'] = 'submit-experiment';
  return {job, fields};
}

function newRequestId() {
  if (window.crypto && crypto.randomUUID) return crypto.randomUUID();
  return `dash-${Date.now()}-${Math.random().toString(16).slice(2)}`;
}

$('submit-form').addEventListener('submit', async (e) => {
  e.preventDefault();
  clearRefusal('submit-form', 'submit-error');
  const {job, fields} = jobFromForm();
  try {
    const created = await api('/api/jobs', {method: 'POST', headers: {'Content-Type': 'application/json'},
      body: JSON.stringify(job)});
    router.go(`#/${created.name}`);
  } catch (err) {
    showRefusal('submit-error', err, fields);
  }
});

// ----- the selected job -----------------------------------------------------------------------

function specText(spec) {
  if (!spec || !spec.spec) return '';
  const s = spec[spec.spec];
  const parts = [];
  if (s.track) parts.push(s.track.track ? id(s.track.track) : s.track.csv_name || 'upload');
  if (s.surface) parts.push(`on ${id(s.surface)}`);
  if (s.preset) parts.push(presetName(s.preset));
  if (s.policy_run) parts.push(`policy ${s.policy_run}`);
  if (s.classical) parts.push('classical controller');
  if (s.reference_plan) parts.push(`reference ${s.reference_plan}`);
  for (const k of Object.keys(s)) {
    if (k.startsWith('_') && s[k]) parts.push(`${s[k]} ${s[s[k]]}`);  // The optional fields that are set.
  }
  if (s.until_lap) parts.push('until lap');
  if (s.allow_surface_mismatch) parts.push('surface mismatch allowed');
  return parts.join(', ');
}

function resultHtml(j) {
  const link = (name) => `<a href="#" data-show="${esc(name)}">${esc(name)}</a>`;
  if (j.result === 'error') {
    return `<span class="error">${codeName(j.error.code)}: ${esc(j.error.message)}</span>`;
  }
  if (j.result === 'plan_result') {
    const r = j.plan_result;
    return `${link(r.plan)} (${link(r.lap)}), lap time ${fmt(r.lap_time_s, 3)} s${r.converged ? ', converged' : ', not converged'}`;
  }
  if (j.result === 'train_result') {
    const r = j.train_result;
    let s = `${r.episodes_done} episodes, ${r.env_steps} env steps`;
    if (r.has_checkpoint) s += `, checkpoint at episode ${r.checkpoint_episode}`;
    if (r._first_lap_time_s) s += `, first lap ${fmt(r.first_lap_time_s, 3)} s at episode ${r.first_lap_episode}`;
    if (r.best_eval_lap_time_s) s += `, best evaluation lap ${fmt(r.best_eval_lap_time_s, 3)} s`;
    return s;
  }
  if (j.result === 'evaluate_result') {
    const r = j.evaluate_result;
    const st = r.statistics || {};
    let s = `${r.laps.length} lap(s)${r.laps.length ? ` (${link(r.laps[0])} …)` : ''}`;
    if (st.laps) {
      s += `, completed ${st.completed_laps}/${st.laps}, best ${fmt(st.lap_time_min_s, 3)} s, mean ` +
          `${fmt(st.lap_time_avg_s, 3)} s, sideslip max ${fmt(st.sideslip_max_deg, 1)}°`;
    }
    return s;
  }
  return '';
}

function renderJobDetail(j) {
  const st = stateName(j.state);
  const start = seconds(j.start_time), end = seconds(j.end_time);
  let html = `<div><b>${esc(j.name)}</b> ${kindName(j.kind)}, <span class="state-${st}">${st}</span>, ` +
      `${esc(j.run)}, ${esc(j.experiment)}`;
  if (j.principal) html += `, by <span class="principal">${esc(j.principal)}</span>`;
  if (selectedSurface) html += `, surface <span class="surface">${esc(id(selectedSurface))}</span>`;
  const where = executionDetail(j.execution);
  if (where) html += `, <span class="executor">${esc(where)}</span>`;
  if (start) html += `, started ${clock(j.start_time)}${end ? `, took ${fmt(end - start, 1)} s` : ''}`;
  if (!ended(j)) html += ` <button id="cancel-job">cancel</button>`;
  html += '</div>';
  if (selectedSpec) html += `<div class="spec">${esc(specText(selectedSpec))}</div>`;
  if (j.progress_text) html += `<div>${esc(j.progress_text)}</div>`;
  const result = resultHtml(j);
  if (result) html += `<div class="result">${result}</div>`;
  $('job-detail').innerHTML = html;
  const cancel = $('cancel-job');
  if (cancel) {
    cancel.onclick = () => api(`/api/${j.name}/cancel`, {method: 'POST'}).catch((err) => {
      $('job-detail').insertAdjacentHTML('beforeend', `<div class="error">${esc(err.message)}</div>`);
    });
  }
}
$('job-detail').addEventListener('click', (e) => {
  const a = e.target.closest('a[data-show]');
  if (!a) return;
  e.preventDefault();
  router.go(`#/${a.dataset.show}`);
});

// ----- live curves ----------------------------------------------------------------------------

// Charts per job kind. x: 'episode' charts show the curriculum stages; a `raw` series is not
// smoothed (the sparse evaluation laps, drawn as points).
const CURVES = {
  train: [
    {title: 'Episode return · evaluation laps', x: 'episode', keys: ['episode_return', 'eval_return'], raw: ['eval_return']},
    {title: 'Lap time s: training · evaluation', x: 'episode', keys: ['lap_time_s', 'eval_lap_time_s'],
      raw: ['eval_lap_time_s']},
    {title: 'Progress m · evaluation laps', x: 'episode', keys: ['progress_m', 'eval_progress_m'], raw: ['eval_progress_m']},
    {title: 'Losses (per update)', x: 'update', keys: ['critic_loss', 'actor_loss']},
    {title: 'Entropy temperature α (per update)', x: 'update', keys: ['alpha']},
  ],
  plan: [
    {title: 'Lap time s (solver progress)', x: 'iteration', keys: ['lap_time_s'], raw: ['lap_time_s']},
    {title: 'Max scaled defect', x: 'iteration', keys: ['max_scaled_defect'], raw: ['max_scaled_defect']},
  ],
  evaluate: [
    {title: 'Lap time s (per lap)', x: 'lap', keys: ['lap_time_s'], raw: ['lap_time_s']},
    {title: 'Progress m (per lap)', x: 'lap', keys: ['progress_m'], raw: ['progress_m']},
  ],
};
const COLOURS = ['#1565c0', '#c62828', '#2e7d32', '#6a1b9a'];
let series = {};       // key -> Map(step -> value)
let stages = [];       // [{step (episode), stage}]
let charts = [];
let watchSource = null;
let redrawPending = false;

// Exponential moving average over the values that are there; gaps stay gaps.
function smooth(values, alpha) {
  let acc = null;
  return values.map((v) => {
    if (v === null || Number.isNaN(v)) return null;
    acc = acc === null ? v : alpha * acc + (1 - alpha) * v;
    return acc;
  });
}

// Draws the curriculum stage boundaries as vertical lines on episode-indexed charts.
function stagePlugin() {
  return {hooks: {draw: [(u) => {
    if (!u.__episodeAxis) return;
    const ctx = u.ctx;
    ctx.save();
    ctx.strokeStyle = '#999';
    ctx.setLineDash([4, 4]);
    ctx.fillStyle = '#666';
    ctx.font = `${10 * devicePixelRatio}px sans-serif`;
    stages.forEach((s, k) => {
      const x = u.valToPos(s.step, 'x', true);
      if (x < u.bbox.left || x > u.bbox.left + u.bbox.width) return;
      ctx.beginPath();
      ctx.moveTo(x, u.bbox.top);
      ctx.lineTo(x, u.bbox.top + u.bbox.height);
      ctx.stroke();
      // Labels step down so that close boundaries stay readable.
      ctx.fillText(`stage ${s.stage}`, x + 3, u.bbox.top + (12 + 12 * (k % 3)) * devicePixelRatio);
    });
    ctx.restore();
  }]}};
}

function buildCharts(kind) {
  $('curves').innerHTML = '';
  charts = (CURVES[kind] || []).map((c) => {
    const div = document.createElement('div');
    div.className = 'curve';
    div.id = `curve-${c.keys[0]}`;
    div.dataset.points = '0';
    $('curves').appendChild(div);
    const raw = c.raw || [];
    const u = new uPlot({
      title: c.title, width: 360, height: 200, plugins: [stagePlugin()],
      scales: {x: {time: false}}, axes: [{label: c.x, labelSize: 20}, {size: 70}],
      series: [{label: c.x}, ...c.keys.map((k, j) => ({label: k, stroke: COLOURS[j], spanGaps: true,
        points: raw.includes(k) ? {show: true, size: 5, fill: COLOURS[j]} : {}}))],
    }, [[], ...c.keys.map(() => [])], div);
    u.__episodeAxis = c.x === 'episode';
    const caption = document.createElement('div');
    caption.className = 'caption';
    div.appendChild(caption);
    return {u, div, caption, keys: c.keys, raw};
  });
}

function redraw() {
  redrawPending = false;
  const alpha = Number($('smoothing').value);
  $('smoothing-value').textContent = alpha.toFixed(2);
  for (const c of charts) {
    const steps = [...new Set(c.keys.flatMap((k) => [...(series[k] || new Map()).keys()]))].sort((a, b) => a - b);
    const column = (k) => steps.map((s) => (series[k] && series[k].has(s) ? series[k].get(s) : null));
    c.u.setData([steps, ...c.keys.map((k) => (c.raw.includes(k) ? column(k) : smooth(column(k), alpha)))]);
    const main = series[c.keys[0]] || new Map();
    c.div.dataset.points = String(main.size);
    const parts = [`${main.size} points`];
    if (main.size) parts.push(`last at ${Math.max(...main.keys())}: ${fmt(main.get(Math.max(...main.keys())), 3)}`);
    for (const k of c.keys.slice(1)) if (series[k] && series[k].size) parts.push(`${series[k].size} ${k}`);
    c.caption.textContent = parts.join(', ');
  }
  $('stages').textContent = stages.length ?
    'curriculum: ' + stages.map((s) => `stage ${s.stage} from episode ${s.step}`).join(', ') : '';
}
const scheduleRedraw = () => { if (!redrawPending) { redrawPending = true; requestAnimationFrame(redraw); } };
$('smoothing').addEventListener('input', scheduleRedraw);

function addMetrics(metrics) {
  for (const m of metrics) {
    if (m.key === 'stage_change') {
      if (!stages.some((s) => s.step === m.step)) stages.push({step: m.step, stage: m.value});
      stages.sort((a, b) => a.step - b.step);
      continue;
    }
    if (!series[m.key]) series[m.key] = new Map();
    series[m.key].set(m.step, m.value === null ? NaN : m.value);
  }
  scheduleRedraw();
}

let selection = 0;  // Bumped on every selection: late answers for an older one are dropped.
let shown = null;   // The plan or lap on the map.

// What a job has to show on the map: its plan, or its first lap.
function jobMapName(j) {
  if (j.result === 'plan_result' && j.plan_result.plan) return j.plan_result.plan;
  if (j.result === 'evaluate_result' && j.evaluate_result.laps.length) return j.evaluate_result.laps[0];
  return null;
}

async function selectJob(name) {
  const mine = ++selection;
  selectedJob = name;
  selectedSpec = null;
  selectedSurface = '';
  if (watchSource) { watchSource.close(); watchSource = null; }
  series = {};
  stages = [];
  let job;
  try { job = await api(`/api/${name}`); } catch (e) { $('job-detail').textContent = e.message; return; }
  if (mine !== selection) return;
  selectedSpec = job.spec;
  if (job.run) {  // The run has the surface the server chose, and the job's spec too.
    try {
      const run = await api(`/api/${job.run}`);
      selectedSpec = selectedSpec || run.spec;
      selectedSurface = run.surface;
    } catch (e) { /* shown without them */ }
    if (mine !== selection) return;
  }
  jobsByName[name] = job;
  $('job-title').textContent = `Job ${id(name)}`;
  renderJobDetail(job);
  document.querySelectorAll('#jobs tr[data-job]').forEach((tr) => tr.classList.toggle('selected', tr.dataset.job === name));
  const kind = kindName(job.kind);
  $('curves-controls').hidden = kind !== 'train';
  buildCharts(kind);
  // What is stored so far, then the live stream from the job's latest event on.
  const keys = [...new Set((CURVES[kind] || []).flatMap((c) => c.keys))];
  if (kind === 'train') keys.push('stage_change');
  await Promise.all(keys.map(async (k) => {
    try {
      const h = await api(`/api/${job.run}/metrics/${k}?max_points=5000`);
      if (mine === selection) addMetrics(h.steps.map((s, i) => ({key: k, step: s, value: h.values[i]})));
    } catch (e) { /* no such metric yet */ }
  }));
  if (mine !== selection) return;
  scheduleRedraw();
  const first = jobMapName(job);
  if (first) show(first);
  else clearMap();
  if (ended(job)) return;
  const source = new EventSource(`/api/${name}/watch?after=${job.last_sequence || 0}`);
  watchSource = source;
  source.addEventListener('metrics', (e) => { if (mine === selection) addMetrics(JSON.parse(e.data)); });
  source.addEventListener('job', (e) => {
    if (mine !== selection) return;
    const j = JSON.parse(e.data);
    jobsByName[j.name] = j;
    renderJobDetail(j);
    const m = jobMapName(j);
    if (m && m !== shown && ended(j)) show(m);
  });
  // The stream ended with the job, or failed for good (e.g. an unknown job): no reconnects.
  source.addEventListener('end', () => source.close());
  source.addEventListener('failure', () => source.close());
}

// ----- the track view (views/track_view.js) ---------------------------------------------------

// Shows a plan or a lap in the track view (a job's result: no new URL).
function show(name) {
  shown = name;
  trackView.open([name]);
}
const clearMap = () => { shown = null; trackView.clear(); };

// ----- laps -----------------------------------------------------------------------------------

let lapQuery = null;  // The filter of the rows shown; a page token is valid with it only.

function lapRow(l) {
  const s = l.statistics || {};
  return `<tr data-lap="${esc(l.name)}"><td>${esc(id(l.name))}</td><td>${esc(id(l.run))}</td>
    <td>${esc(l.track)}</td><td>${esc(id(l.surface))}</td><td>${esc(l.method)}</td><td>${l.completed ? fmt(l.lap_time_s, 3) : esc(endReason(l.end_reason))}</td>
    <td>${fmt(s.sideslip_max_deg, 1)}</td><td>${fmt(s.speed_max_mps, 1)} / ${fmt(s.speed_avg_mps, 1)}</td>
    <td>${fmt(s.yaw_error_max_deg, 1)}</td><td>${fmt(s.offset_max_m, 2)} / ${fmt(s.offset_avg_m, 2)}</td></tr>`;
}

let lapPages = 0;  // Pages shown; the periodic refresh reloads the first while only it is shown.

async function loadLaps(more) {
  $('lap-error').textContent = '';
  if (!more) {
    lapQuery = new URLSearchParams({track: $('lap-track').value.trim(), surface: $('lap-surface').value,
      method: $('lap-method').value.trim(),
      run: $('lap-run').value.trim(), completed: $('lap-completed').checked ? '1' : '0', page_size: '100'});
    if ($('lap-max').value.trim() !== '') lapQuery.set('max_time', $('lap-max').value.trim());
    lapQuery.delete('page_token');
    lapPages = 0;
  }
  try {
    const r = await api(`/api/laps?${lapQuery}`);
    const body = $('laps').tBodies[0];
    if (!more) body.innerHTML = '';
    body.insertAdjacentHTML('beforeend', r.laps.map(lapRow).join(''));
    if (!body.rows.length) body.innerHTML = '<tr class="empty"><td colspan="10">no laps match</td></tr>';
    lapQuery.set('page_token', r.next_page_token);
    $('laps-more').hidden = !r.next_page_token;
    lapPages++;
    markShownLap();
  } catch (err) {
    $('lap-error').textContent = err.message;
  }
}

// The periodic refresh: the first page again under the same filter (new laps of running jobs
// and laps saved by clients appear), unless more pages are shown.
async function refreshLaps() {
  if (!lapQuery || lapPages !== 1) return;
  const q = new URLSearchParams(lapQuery);
  q.delete('page_token');
  let r;
  try { r = await api(`/api/laps?${q}`); } catch (err) { return; }
  if (lapPages !== 1 || String(q) !== String((() => { const c = new URLSearchParams(lapQuery); c.delete('page_token'); return c; })())) return;
  const html = r.laps.map(lapRow).join('') || '<tr class="empty"><td colspan="10">no laps match</td></tr>';
  const body = $('laps').tBodies[0];
  if (body.dataset.html !== html) { body.innerHTML = html; body.dataset.html = html; markShownLap(); }
  lapQuery.set('page_token', r.next_page_token);
  $('laps-more').hidden = !r.next_page_token;
  $('laps').dataset.refreshes = String(Number($('laps').dataset.refreshes || 0) + 1);
}

// The lap in the track view, marked in the table.
function markShownLap() {
  document.querySelectorAll('#laps tr[data-lap]').forEach((tr) => tr.classList.toggle('selected', trackView.names()[0] === tr.dataset.lap));
}
$('lap-filters').addEventListener('submit', (e) => { e.preventDefault(); loadLaps(false); });
$('laps-more').addEventListener('click', () => loadLaps(true));
$('laps').addEventListener('click', (e) => {
  const tr = e.target.closest('tr[data-lap]');
  if (tr) router.go(`#/${tr.dataset.lap}`);
});

// ----- runs and their comparison --------------------------------------------------------------

let runPages = 1;  // Pages of runs shown; a refresh reloads as many.
const selectedRuns = new Set();  // Ticked runs: kept across refreshes (the state, not the DOM).
let comparedRuns = [];  // The runs in the comparison table; a refresh renders them again.

function runRow(r) {
  return `<tr data-run="${esc(r.name)}"><td><input type="checkbox" value="${esc(r.name)}"${selectedRuns.has(r.name) ? ' checked' : ''}></td>
    <td><a href="#/runs/${esc(id(r.name))}" title="its scalars">${esc(id(r.name))}</a></td><td>${esc(id(r.experiment))}</td><td>${kindName(r.kind)}</td><td>${esc(id(r.surface))}</td>
    <td class="state-${stateName(r.state)}">${stateName(r.state)}</td>
    <td>${r.has_checkpoint ? `episode ${r.checkpoint_episode}` : ''}</td>
    <td>${esc(Object.entries(r.params).sort().map(([k, v]) => `${k}=${v}`).join(' '))}</td></tr>`;
}

async function loadRuns() {
  const experiment = $('run-experiment').value;
  const rows = [];
  let token = '';
  let pages = 0;
  do {
    const q = new URLSearchParams({experiment, page_size: '50', page_token: token});
    const r = await api(`/api/runs?${q}`);
    rows.push(...r.runs);
    token = r.next_page_token;
    pages++;
  } while (token && pages < runPages);
  if (experiment !== $('run-experiment').value) return;
  $('runs').tBodies[0].innerHTML = rows.map(runRow).join('') ||
      '<tr class="empty"><td colspan="8">no runs yet</td></tr>';
  $('runs-more').hidden = !token;
  scalars.listRuns(rows);
  if (comparedRuns.length) await compareRuns(comparedRuns);
  $('runs').dataset.refreshes = String(Number($('runs').dataset.refreshes || 0) + 1);
}

async function loadExperiments() {
  const experiments = await api('/api/experiments');
  const select = $('run-experiment');
  const current = select.value;
  select.innerHTML = '<option value="">all experiments</option>' + experiments.map((e) =>
    `<option value="${esc(e.name)}">${esc(id(e.name))} (${e.run_count})</option>`).join('');
  select.value = experiments.some((e) => e.name === current) ? current : '';
}
$('run-experiment').addEventListener('change', () => { runPages = 1; loadRuns().catch(() => {}); });
$('runs-more').addEventListener('click', () => { runPages++; loadRuns().catch(() => {}); });
$('runs').addEventListener('change', (e) => {
  if (e.target.type !== 'checkbox') return;
  if (e.target.checked) selectedRuns.add(e.target.value); else selectedRuns.delete(e.target.value);
});
$('compare').addEventListener('click', () => {
  router.go(`#/compare?runs=${[...selectedRuns].map(id).join(',')}`);
});

// The fastest completed lap of a run (ListLaps lists those first), or null.
async function bestLap(run) {
  const r = await api(`/api/laps?${new URLSearchParams({run, completed: '1', page_size: '1'})}`);
  return r.laps[0] || null;
}

// The comparison of `names` (run names) side by side: seed, duration, best lap, params and
// latest metrics.
async function compareRuns(names) {
  comparedRuns = names;
  let runs, laps;
  try {
    [runs, laps] = await Promise.all([Promise.all(names.map((name) => api(`/api/${name}`))),
      Promise.all(names.map((name) => bestLap(name).catch(() => null)))]);
  } catch (err) {
    $('comparison').innerHTML = `<tr><td class="error">${esc(err.message)}</td></tr>`;
    return;
  }
  if (names !== comparedRuns) return;
  const keys = new Set();
  runs.forEach((r) => {
    Object.keys(r.params).forEach((k) => keys.add('param ' + k));
    Object.keys(r.latest_metrics).forEach((k) => keys.add('metric ' + k));
  });
  const cell = (r, k) => {
    const [kind, name] = k.split(' ');
    const v = kind === 'param' ? r.params[name] : r.latest_metrics[name];
    if (v === undefined) return '–';
    return esc(typeof v === 'number' ? v.toPrecision(6) : v === null ? 'NaN' : v);
  };
  const row = (label, f) => `<tr><td>${label}</td>${runs.map((r, j) => `<td>${f(r, j)}</td>`).join('')}</tr>`;
  $('comparison').innerHTML = `<tr><th></th>${runs.map((r) => `<th>${esc(r.name)}</th>`).join('')}</tr>` +
    row('experiment', (r) => esc(id(r.experiment))) +
    row('kind', (r) => kindName(r.kind)) +
    row('surface', (r) => esc(id(r.surface))) +
    row('state', (r) => `<span class="state-${stateName(r.state)}">${stateName(r.state)}</span>` +
        (r.error ? ` <span class="error">${esc(r.error.message)}</span>` : '')) +
    row('seed', (r) => esc(r.seed)) +
    row('duration s', (r) => (seconds(r.start_time) ? fmt((seconds(r.end_time) || Date.now() / 1000) - seconds(r.start_time), 1) +
        (seconds(r.end_time) ? '' : ' (running)') : '–')) +
    row('best lap s', (r, j) => (laps[j] ? `<a href="#/${esc(laps[j].name)}">${fmt(laps[j].lap_time_s, 3)}</a> (${esc(laps[j].method)})` : '–')) +
    row('checkpoint', (r) => (r.has_checkpoint ? `episode ${r.checkpoint_episode}` : '–')) +
    [...keys].sort().map((k) => row(esc(k), (r) => cell(r, k))).join('');
}

// The surfaces the server knows (tarmac, the default, first) in the form and the lap filter.
async function loadSurfaces() {
  const list = await api('/api/surfaces');
  const options = list.map((s) => `<option value="${esc(s.name)}" title="${esc(s.description)}">${esc(id(s.name))}</option>`).join('');
  $('submit-surface').insertAdjacentHTML('beforeend', options);
  $('lap-surface').insertAdjacentHTML('beforeend', options);
  studies.listSurfaces(list);
}

async function start() {
  showKindFields();
  loadSurfaces().catch((e) => { $('lap-error').textContent = `surfaces: ${e.message}`; });
  try {
    const info = await api('/api/info');
    $('server-info').textContent = `driftlabd ${info.version} · ${info.database} · ${info.workers} worker(s) · ` +
        `${info.executor ? `${info.executor} executor · ` : ''}sessions ${info.open_sessions}/${info.max_sessions}`;
  } catch (e) {
    $('server-info').textContent = `server unreachable: ${e.message}`;
  }
  connectEvents();
  loadLaps(false);
  const refreshRuns = () => loadExperiments().catch(() => {}).then(() => loadRuns()).catch(() => {});
  refreshRuns();
  setInterval(() => { refreshRuns(); refreshLaps(); }, 5000);
  router.start();
}

// The URL's routes (views/router.js); each shows its view and scrolls to it.
const into = (section) => $(section).scrollIntoView({block: 'start'});
const runNames = (params) => (params.get('runs') || '').split(',').filter(Boolean).map((r) => `runs/${id(r)}`);
router.on('/jobs/(\\d+)', (m) => { selectJob(`jobs/${m[1]}`); });
router.on('/(laps|plans)/(\\d+)', (m, params) => {
  const names = [`${m[1]}/${m[2]}`, ...(params.get('with') || '').split(',').filter((n) => /^(laps|plans)\/\d+$/.test(n))];
  trackView.open(names).then((ok) => {
    if (!ok) return;
    shown = names[0];
    markShownLap();
    // The plan added to a lap goes into the URL, so that the link shows the same.
    const all = trackView.names();
    if (all.length > names.length) history.replaceState(null, '', `#/${all[0]}?with=${all.slice(1).join(',')}`);
  });
  into('track-panel');
});
router.on('/runs/(\\d+)', (m) => { scalars.show([`runs/${m[1]}`]); into('scalars-panel'); });
router.on('/scalars', (m, params) => { scalars.show(runNames(params)); into('scalars-panel'); });
router.on('/compare', (m, params) => {
  const names = runNames(params);
  selectedRuns.clear();
  names.forEach((n) => selectedRuns.add(n));
  document.querySelectorAll('#runs tbody input[type=checkbox]').forEach((c) => { c.checked = selectedRuns.has(c.value); });
  if (names.length) compareRuns(names); else { comparedRuns = []; $('comparison').innerHTML = ''; }
  into('runs-panel');
});
router.on('/studies/(\\d+)', (m) => { studies.show(`studies/${m[1]}`); into('study-panel'); });
router.on('/(jobs|track|laps|studies)', (m) => into(`${m[1]}-panel`));
trackView.init();
scalars.init();
studies.init();
start();
