// The dashboard page: jobs (live), a job's curves (live, smoothed, with curriculum stages), the
// track map of a plan or lap coloured by speed with its sideslip, the laps table and run
// comparison. Data comes from the bridge (server.js); charts are uPlot.
'use strict';

const $ = (id) => document.getElementById(id);
const api = async (path, init) => {
  const r = await fetch(path, init);
  const body = await r.json();
  if (!r.ok) throw new Error(body.error || r.statusText);
  return body;
};
const esc = (s) => String(s).replace(/[&<>"]/g, (c) => ({'&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;'}[c]));
const stateName = (s) => String(s).replace('JOB_STATE_', '').toLowerCase();
const kindName = (k) => String(k).replace('JOB_KIND_', '').toLowerCase();
const fmt = (v, d = 2) => (v === null || v === undefined || Number.isNaN(v) ? '–' : Number(v).toFixed(d));

// ----- jobs -----------------------------------------------------------------------------------

let jobsById = {};
let selectedJob = null;

function renderJobs(jobs) {
  jobsById = {};
  const rows = jobs.map((j) => {
    jobsById[j.id] = j;
    const st = stateName(j.state);
    return `<tr data-job="${esc(j.id)}" class="${j.id === selectedJob ? 'selected' : ''}">
      <td>${esc(j.id)}</td><td>${kindName(j.kind)}</td><td class="state-${st}">${st}</td>
      <td><span class="bar"><span style="width:${Math.round(100 * j.progress)}%"></span></span></td>
      <td>${esc(j.progress_text).slice(0, 60)}</td></tr>`;
  });
  $('jobs').tBodies[0].innerHTML = rows.join('');
  if (selectedJob && jobsById[selectedJob]) renderJobDetail(jobsById[selectedJob]);
}

function connectEvents() {
  const es = new EventSource('/api/events');
  es.addEventListener('jobs', (e) => { $('connection').className = 'badge'; renderJobs(JSON.parse(e.data)); });
  es.addEventListener('failure', () => { $('connection').className = 'badge down'; });
  es.onerror = () => { $('connection').className = 'badge down'; };
}

$('jobs').addEventListener('click', (e) => {
  const tr = e.target.closest('tr[data-job]');
  if (tr) selectJob(tr.dataset.job);
});

$('submit-form').addEventListener('submit', async (e) => {
  e.preventDefault();
  $('submit-error').textContent = '';
  const kind = $('submit-kind').value;
  const body = {track: {name: $('submit-track').value}};
  if (kind === 'train') {
    body.preset = $('submit-preset').value;
    body.episodes = Number($('submit-episodes').value);
  }
  try {
    const job = await api(`/api/jobs/${kind}`, {method: 'POST', body: JSON.stringify(body)});
    selectJob(job.id);
  } catch (err) {
    $('submit-error').textContent = err.message;
  }
});

function renderJobDetail(j) {
  const st = stateName(j.state);
  let html = `<b>${esc(j.id)}</b> ${kindName(j.kind)}, <span class="state-${st}">${st}</span>, run ${j.run_id}`;
  if (j.plan_id) html += `, plan ${j.plan_id}`;
  if (j.lap_time_s) html += `, lap time ${fmt(j.lap_time_s, 3)} s`;
  if (j.error) html += ` <span class="error">${esc(j.error)}</span>`;
  if (st === 'queued' || st === 'running') html += ` <button id="cancel-job">cancel</button>`;
  $('job-detail').innerHTML = html;
  const cancel = $('cancel-job');
  if (cancel) cancel.onclick = () => api(`/api/jobs/${j.id}/cancel`, {method: 'POST'}).catch(() => {});
}

// ----- live curves ----------------------------------------------------------------------------

const CURVES = [
  {title: 'Episode return', keys: ['episode_return']},
  {title: 'Lap time (s): training, evaluation', keys: ['lap_time_s', 'eval_lap_time_s']},
  {title: 'Losses', keys: ['critic_loss', 'actor_loss']},
  {title: 'Entropy temperature α', keys: ['alpha']},
];
const COLOURS = ['#1565c0', '#c62828', '#2e7d32', '#6a1b9a'];
let series = {};       // key -> Map(step -> value)
let stages = [];       // [{step (episode), stage}]
let charts = [];
let watchSource = null;
let redrawPending = false;

function smooth(values, alpha) {
  let acc = null;
  return values.map((v) => {
    if (v === null || Number.isNaN(v)) return acc;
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

function buildCharts() {
  $('curves').innerHTML = '';
  charts = CURVES.map((c, i) => {
    const div = document.createElement('div');
    div.className = 'curve';
    div.id = `curve-${c.keys[0]}`;
    div.dataset.points = '0';
    $('curves').appendChild(div);
    const u = new uPlot({
      title: c.title, width: 360, height: 200, plugins: [stagePlugin()],
      scales: {x: {time: false}}, axes: [{}, {size: 70}],
      series: [{label: 'step'}, ...c.keys.map((k, j) => ({label: k, stroke: COLOURS[j], spanGaps: true}))],
    }, [[], ...c.keys.map(() => [])], div);
    u.__episodeAxis = !['critic_loss', 'alpha'].includes(c.keys[0]);
    return {u, div, keys: c.keys};
  });
}

function redraw() {
  redrawPending = false;
  const alpha = Number($('smoothing').value);
  $('smoothing-value').textContent = alpha.toFixed(2);
  for (const c of charts) {
    const steps = [...new Set(c.keys.flatMap((k) => [...(series[k] || new Map()).keys()]))].sort((a, b) => a - b);
    const data = [steps, ...c.keys.map((k) => smooth(steps.map((s) => (series[k] && series[k].has(s) ? series[k].get(s) : null)), alpha))];
    c.u.setData(data);
    c.div.dataset.points = String((series[c.keys[0]] || new Map()).size);
  }
}
const scheduleRedraw = () => { if (!redrawPending) { redrawPending = true; requestAnimationFrame(redraw); } };
$('smoothing').addEventListener('input', scheduleRedraw);

function addMetrics(metrics) {
  for (const m of metrics) {
    if (m.key === 'stage_change') { stages.push({step: m.step, stage: m.value}); continue; }
    if (!series[m.key]) series[m.key] = new Map();
    series[m.key].set(m.step, m.value === null ? NaN : m.value);
  }
  scheduleRedraw();
}

let selection = 0;  // Bumped on every selection: late answers for an older one are dropped.

async function selectJob(id) {
  const mine = ++selection;
  selectedJob = id;
  if (watchSource) { watchSource.close(); watchSource = null; }
  series = {};
  stages = [];
  let job = jobsById[id];
  try { job = await api(`/api/jobs/${id}`); } catch (e) { return; }
  if (mine !== selection) return;
  $('job-title').textContent = `Job ${id}`;
  renderJobDetail(job);
  renderJobs(Object.values(jobsById).sort((a, b) => Number(b.id.split('-')[1]) - Number(a.id.split('-')[1])));
  const train = kindName(job.kind) === 'train';
  $('curves-controls').hidden = !train;
  if (train) {
    buildCharts();
    // What is stored so far, then the live stream from the job's latest event on.
    const keys = ['episode_return', 'lap_time_s', 'eval_lap_time_s', 'critic_loss', 'actor_loss', 'alpha',
      'stage_change'];
    await Promise.all(keys.map(async (k) => {
      try {
        const h = await api(`/api/runs/${job.run_id}/metrics/${k}?max_points=5000`);
        if (mine === selection) addMetrics(h.steps.map((s, i) => ({key: k, step: s, value: h.values[i]})));
      } catch (e) { /* no such metric yet */ }
    }));
    if (mine !== selection) return;
  } else {
    $('curves').innerHTML = '';
    charts = [];
  }
  const source = new EventSource(`/api/watch/${id}?after=${job.last_sequence || 0}`);
  watchSource = source;
  source.addEventListener('metrics', (e) => { if (mine === selection) addMetrics(JSON.parse(e.data)); });
  source.addEventListener('job', (e) => {
    if (mine !== selection) return;
    const j = JSON.parse(e.data);
    jobsById[j.id] = j;
    renderJobDetail(j);
    if (j.plan_id && stateName(j.state) === 'succeeded') showPlan(j.plan_id);
  });
  // The stream ended with the job, or failed for good (e.g. an unknown job): no reconnects.
  source.addEventListener('end', () => source.close());
  source.addEventListener('failure', () => source.close());
  if (job.plan_id) showPlan(job.plan_id);
  else if (job.lap_ids && job.lap_ids.length) showLap(job.lap_ids[0]);
  else clearMap();
}

// ----- track map and sideslip -----------------------------------------------------------------

let sideslipChart = null;

function speedColour(v, lo, hi) {
  const t = hi > lo ? (v - lo) / (hi - lo) : 0.5;
  const hue = 240 * (1 - Math.min(1, Math.max(0, t)));  // Blue slow ... red fast.
  return `hsl(${hue}, 85%, 45%)`;
}

function drawMap(title, x, y, speed, along, sideslipRad) {
  $('map-title').textContent = title;
  const canvas = $('map');
  const ctx = canvas.getContext('2d');
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const n = Math.min(x.length, y.length, speed.length);
  if (n < 2) return;
  const minX = Math.min(...x), maxX = Math.max(...x), minY = Math.min(...y), maxY = Math.max(...y);
  const scale = 0.9 * Math.min(canvas.width / (maxX - minX || 1), canvas.height / (maxY - minY || 1));
  const ox = (canvas.width - scale * (maxX - minX)) / 2, oy = (canvas.height - scale * (maxY - minY)) / 2;
  const px = (i) => ox + scale * (x[i] - minX), py = (i) => canvas.height - (oy + scale * (y[i] - minY));
  const lo = Math.min(...speed), hi = Math.max(...speed);
  ctx.lineWidth = 3;
  for (let i = 1; i < n; i++) {
    ctx.strokeStyle = speedColour(speed[i], lo, hi);
    ctx.beginPath();
    ctx.moveTo(px(i - 1), py(i - 1));
    ctx.lineTo(px(i), py(i));
    ctx.stroke();
  }
  canvas.dataset.points = String(n);
  $('map-legend').innerHTML = `speed <span style="color:${speedColour(lo, lo, hi)}">${fmt(lo, 1)}</span> … ` +
      `<span style="color:${speedColour(hi, lo, hi)}">${fmt(hi, 1)}</span> m/s`;
  const deg = sideslipRad.map((b) => (b * 180) / Math.PI);
  if (!sideslipChart) {
    sideslipChart = new uPlot({width: 420, height: 240, scales: {x: {time: false}},
      series: [{label: 'time s'}, {label: 'sideslip °', stroke: '#c62828'}]}, [along, deg], $('sideslip'));
  } else {
    sideslipChart.setData([along, deg]);
  }
}

function clearMap() {
  const canvas = $('map');
  canvas.getContext('2d').clearRect(0, 0, canvas.width, canvas.height);
  canvas.dataset.points = '0';
  $('map-title').textContent = 'Track map (select a plan, a lap, or a plan or evaluate job)';
  $('map-legend').textContent = '';
  if (sideslipChart) sideslipChart.setData([[], []]);
}

async function showPlan(id) {
  const p = await api(`/api/plans/${id}`);
  drawMap(`Plan ${id}: ${p.track}, ${fmt(p.lap_time_s, 3)} s`, p.nodes.x_m, p.nodes.y_m, p.nodes.speed_mps,
          p.nodes.time_s, p.nodes.sideslip_rad);
}

async function showLap(id) {
  const l = await api(`/api/laps/${id}`);
  drawMap(`Lap ${id}: ${l.track}, ${l.method}, ${l.completed ? fmt(l.lap_time_s, 3) + ' s' : l.end_reason}`,
          l.trace.x_m, l.trace.y_m, l.trace.speed_mps, l.trace.time_s, l.trace.sideslip_rad);
}

// ----- laps and runs --------------------------------------------------------------------------

async function loadLaps() {
  const q = new URLSearchParams({track: $('lap-track').value, method: $('lap-method').value,
    max_time: $('lap-max').value || 0, completed: $('lap-completed').checked ? '1' : '0'});
  const laps = await api(`/api/laps?${q}`);
  $('laps').tBodies[0].innerHTML = laps.map((l) => `<tr data-lap="${l.id}"><td>${l.id}</td><td>${l.run_id}</td>
    <td>${esc(l.track)}</td><td>${esc(l.method)}</td><td>${l.completed ? fmt(l.lap_time_s, 3) : esc(l.end_reason)}</td>
    <td>${fmt(l.sideslip_max_deg, 1)}</td><td>${fmt(l.speed_max_mps, 1)} / ${fmt(l.speed_avg_mps, 1)}</td>
    <td>${fmt(l.yaw_error_max_deg, 1)}</td><td>${fmt(l.offset_max_m, 2)} / ${fmt(l.offset_avg_m, 2)}</td></tr>`).join('');
}
$('lap-filters').addEventListener('submit', (e) => { e.preventDefault(); loadLaps().catch(() => {}); });
$('laps').addEventListener('click', (e) => {
  const tr = e.target.closest('tr[data-lap]');
  if (tr) showLap(Number(tr.dataset.lap));
});

async function loadRuns() {
  const runs = await api('/api/runs');
  $('runs').tBodies[0].innerHTML = runs.map((r) => `<tr><td><input type="checkbox" value="${r.id}"></td>
    <td>${r.id}</td><td>${esc(r.experiment)}</td><td>${kindName(r.kind)}</td><td>${esc(r.status)}</td>
    <td>${esc(Object.entries(r.params).map(([k, v]) => `${k}=${v}`).join(' '))}</td></tr>`).join('');
}
$('compare').addEventListener('click', async () => {
  const ids = [...document.querySelectorAll('#runs input:checked')].map((c) => c.value);
  const runs = await Promise.all(ids.map((id) => api(`/api/runs/${id}`)));
  const keys = new Set();
  runs.forEach((r) => { Object.keys(r.params).forEach((k) => keys.add('param ' + k)); Object.keys(r.latest_metrics).forEach((k) => keys.add('metric ' + k)); });
  const cell = (r, k) => {
    const [kind, name] = k.split(' ');
    const v = kind === 'param' ? r.params[name] : r.latest_metrics[name];
    return v === undefined ? '–' : esc(typeof v === 'number' ? v.toPrecision(6) : v);
  };
  $('comparison').innerHTML = `<tr><th></th>${runs.map((r) => `<th>run ${r.id}</th>`).join('')}</tr>` +
    `<tr><td>status</td>${runs.map((r) => `<td>${esc(r.status)}</td>`).join('')}</tr>` +
    [...keys].sort().map((k) => `<tr><td>${esc(k)}</td>${runs.map((r) => `<td>${cell(r, k)}</td>`).join('')}</tr>`).join('');
});

async function start() {
  try {
    const info = await api('/api/info');
    $('server-info').textContent = `driftlabd ${info.version} · ${info.database} · ${info.workers} worker(s)`;
  } catch (e) {
    $('server-info').textContent = `server unreachable: ${e.message}`;
  }
  connectEvents();
  loadLaps().catch(() => {});
  loadRuns().catch(() => {});
  setInterval(() => { loadRuns().catch(() => {}); }, 5000);
}
start();
