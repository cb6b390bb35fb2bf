// Helpers every view shares: the bridge's JSON, formatting, the colour scales, interpolation
// along s, and the PNG and CSV export of a chart. A plain script: its names are globals of the
// page (views/*.js and app.js load in order, index.html).
'use strict';

const $ = (id) => document.getElementById(id);

// Fetches JSON from the bridge; a failure throws an Error with the server's message (and the
// bridge's hint about a refused token or a failed TLS handshake), its gRPC code and the
// BadRequest field violations ([{field, description}]).
const api = async (path, init) => {
  const r = await fetch(path, init);
  let body;
  try { body = await r.json(); } catch (e) { body = {error: `${r.status} ${r.statusText}`}; }
  if (!r.ok) {
    const err = new Error((body.error || r.statusText) + (body.hint ? ` (${body.hint})` : ''));
    err.code = body.code;
    err.violations = body.field_violations || [];
    throw err;
  }
  return body;
};
// Shows a refused request's message and field violations in the element `box`, and marks the
// inputs they name: `fields` maps a request field ("job.spec.plan.ds_m") to an input's id; a
// violation of that field or of one inside it ("job.spec.plan.track.track",
// "study.spec.tracks[0].track") marks the input of the longest such field (indices [N] aside).
function showRefusal(box, err, fields) {
  // Each violation as "field: description" (or the description alone when it starts with the
  // field), but not again when it is the message itself.
  const list = (err.violations || []).map((v) => {
    const rest = v.description.startsWith(v.field) ? v.description.slice(v.field.length) : `: ${v.description}`;
    return v.field + rest === err.message ? '' : `<li><b>${esc(v.field)}</b>${esc(rest)}</li>`;
  }).join('');
  $(box).innerHTML = `<div>${esc(err.message)}${err.code ? ` <small>(${codeName(err.code)})</small>` : ''}</div>` +
      (list ? `<ul class="violations">${list}</ul>` : '');
  // A refusal without violations (NOT_FOUND for an unknown track) may still name its field
  // first ("study.spec.tracks[0].track: ...").
  const named = (err.message.match(/^((?:job|study)\.[\w.[\]]+): /) || [])[1];
  const marks = (err.violations || []).length ? err.violations : named ? [{field: named, description: err.message}] : [];
  for (const v of marks) {
    const field = v.field.replace(/\[\d+\]/g, '');
    const path = Object.keys(fields).filter((f) => field === f || field.startsWith(f + '.'))
        .sort((a, b) => b.length - a.length)[0];
    if (path) { $(fields[path]).classList.add('invalid'); $(fields[path]).title = v.description; }
  }
}

// Clears what showRefusal showed for the form `form`.
function clearRefusal(form, box) {
  $(box).innerHTML = '';
  document.querySelectorAll(`#${form} .invalid`).forEach((el) => { el.classList.remove('invalid'); el.title = ''; });
}

const esc = (s) => String(s === undefined || s === null ? '' : s)
    .replace(/[&<>"]/g, (c) => ({'&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;'}[c]));
const fmt = (v, d = 2) => (v === null || v === undefined || Number.isNaN(v) ? '–' : Number(v).toFixed(d));
const id = (name) => String(name || '').split('/').pop();  // "jobs/3" -> "3".
const enumName = (v, prefix) => String(v || '').replace(prefix, '').toLowerCase();
const stateName = (s) => enumName(s, 'JOB_STATE_');
const kindName = (k) => enumName(k, 'JOB_KIND_');
const endReason = (r) => enumName(r, 'END_REASON_').replace(/_/g, ' ');
const presetName = (p) => enumName(p, 'PRESET_').replace(/_/g, '-');
const presetEnum = (name) => 'PRESET_' + name.toUpperCase().replace(/-/g, '_');
const seconds = (t) => (t ? t.seconds + t.nanos / 1e9 : null);  // A Timestamp as Unix seconds.
const clock = (t) => (t ? new Date(seconds(t) * 1000).toLocaleTimeString() : '–');
const CODES = ['OK', 'CANCELLED', 'UNKNOWN', 'INVALID_ARGUMENT', 'DEADLINE_EXCEEDED', 'NOT_FOUND', 'ALREADY_EXISTS',
  'PERMISSION_DENIED', 'RESOURCE_EXHAUSTED', 'FAILED_PRECONDITION', 'ABORTED', 'OUT_OF_RANGE', 'UNIMPLEMENTED',
  'INTERNAL', 'UNAVAILABLE', 'DATA_LOSS', 'UNAUTHENTICATED'];
const codeName = (c) => CODES[c] || `code ${c}`;
const ended = (j) => !['queued', 'running', 'unspecified'].includes(stateName(j.state));
// "3 s ago", "4 min ago", "2 h ago" for a Timestamp; a time ahead of this clock reads "0 s ago".
const ago = (t) => {
  const s = Math.max(0, Math.round(Date.now() / 1000 - seconds(t)));
  return s < 120 ? `${s} s ago` : s < 7200 ? `${Math.floor(s / 60)} min ago` : `${Math.floor(s / 3600)} h ago`;
};
const minOf = (a) => a.reduce((m, v) => (v === null || Number.isNaN(v) || v >= m ? m : v), Infinity);
const maxOf = (a) => a.reduce((m, v) => (v === null || Number.isNaN(v) || v <= m ? m : v), -Infinity);
const DEG = 180 / Math.PI;

// The colour of v on the speed scale (blue slow ... red fast) over [lo, hi].
function speedColour(v, lo, hi) {
  const t = hi > lo ? (v - lo) / (hi - lo) : 0.5;
  const hue = 240 * (1 - Math.min(1, Math.max(0, t)));
  return `hsl(${hue}, 85%, 45%)`;
}
// The colour of v on a diverging scale over [-lim, lim] (blue negative, grey 0, red positive):
// sideslip, whose sign says which way the car slides.
function divergingColour(v, lim) {
  const t = lim > 0 ? Math.max(-1, Math.min(1, v / lim)) : 0;
  return t < 0 ? `hsl(220, ${Math.round(85 * -t)}%, ${Math.round(60 - 15 * -t)}%)`
    : `hsl(0, ${Math.round(85 * t)}%, ${Math.round(60 - 15 * t)}%)`;
}

// Line colours of overlaid series (runs, laps): the first is the plan's or the first run's.
const SERIES_COLOURS = ['#1565c0', '#c62828', '#2e7d32', '#6a1b9a', '#ef6c00', '#00838f', '#ad1457', '#5d4037'];

// y at x by linear interpolation over increasing xs; null outside [xs[0], xs[n-1]].
function interpolate(xs, ys, x) {
  const n = xs.length;
  if (!n || x < xs[0] || x > xs[n - 1] || Number.isNaN(x)) return null;
  let lo = 0, hi = n - 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (xs[mid] <= x) lo = mid; else hi = mid;
  }
  const a = ys[lo], b = ys[hi];
  if (a === null || b === null) return null;
  const span = xs[hi] - xs[lo];
  return span > 0 ? a + ((b - a) * (x - xs[lo])) / span : a;
}

// A file download of `href` named `filename` (what a person's browser saves).
function download(href, filename) {
  const a = document.createElement('a');
  a.href = href;
  a.download = filename;
  document.body.appendChild(a);
  a.click();
  a.remove();
}

// A PNG (data:image/png URL) of a uPlot chart or a canvas, on white, with its title on top.
function chartPng(chartOrCanvas, title) {
  const src = chartOrCanvas instanceof HTMLCanvasElement ? chartOrCanvas : chartOrCanvas.ctx.canvas;
  const head = title ? 24 * devicePixelRatio : 0;
  const out = document.createElement('canvas');
  out.width = src.width;
  out.height = src.height + head;
  const ctx = out.getContext('2d');
  ctx.fillStyle = '#fff';
  ctx.fillRect(0, 0, out.width, out.height);
  if (title) {
    ctx.fillStyle = '#222';
    ctx.font = `${13 * devicePixelRatio}px sans-serif`;
    ctx.fillText(title, 8 * devicePixelRatio, 17 * devicePixelRatio);
  }
  ctx.drawImage(src, 0, head);
  return out.toDataURL('image/png');
}

// CSV text of columns ([name, values]), one row per index, with a header row; empty cells for
// missing values.
function csvText(columns) {
  const quote = (s) => (/[",\n]/.test(s) ? `"${s.replace(/"/g, '""')}"` : s);
  const rows = Math.max(0, ...columns.map(([, v]) => v.length));
  const lines = [columns.map(([n]) => quote(String(n))).join(',')];
  for (let i = 0; i < rows; i++) {
    lines.push(columns.map(([, v]) => (v[i] === null || v[i] === undefined || Number.isNaN(v[i]) ? '' : String(v[i]))).join(','));
  }
  return lines.join('\n') + '\n';
}

// "PNG" and "CSV" buttons for a chart: png() gives [canvas or uPlot, title], csv() the columns.
function exportButtons(name, png, csv) {
  const span = document.createElement('span');
  span.className = 'export';
  const button = (label, onClick) => {
    const b = document.createElement('button');
    b.type = 'button';
    b.textContent = label;
    b.title = `${label} of this chart`;
    b.addEventListener('click', onClick);
    span.appendChild(b);
  };
  const file = name.replace(/[^\w.-]+/g, '_');
  button('PNG', () => { const [c, title] = png(); download(chartPng(c, title), `${file}.png`); });
  button('CSV', () => download(URL.createObjectURL(new Blob([csvText(csv())], {type: 'text/csv'})), `${file}.csv`));
  return span;
}
