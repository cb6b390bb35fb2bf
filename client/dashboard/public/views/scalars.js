// The scalars page, as TensorBoard's: every metric the chosen runs stored (the keys of each
// run's latest_metrics, RunService.GetMetricHistory per key), one chart per key with the runs
// overlaid (raw faint, smoothed solid: TensorBoard's debiased EMA), an x-axis of episodes, env
// steps or wall time, and the curriculum stage changes marked (stage_change, per run).
//
// x-axis: metrics stored per episode (step = episode) map to env steps through the run's
// env_steps metric (episode -> env steps); those stored per critic update (UPDATE_KEYS) are
// placed by their wall time on the env_steps metric's (wall time -> episode, env steps). Wall
// time is each point's wall_time_s (since the job started). A run without env_steps (plan and
// evaluate runs) keeps its own step.
'use strict';

const UPDATE_KEYS = new Set(['critic_loss', 'actor_loss', 'alpha', 'entropy', 'q_mean']);
const X_TITLES = {episode: 'episode', env_steps: 'env steps', wall_time: 'wall time (s)'};
const NOT_CHARTED = new Set(['stage_change']);

// TensorBoard's smoothing: an EMA with weight w, debiased by 1 - w^n (n points so far).
function smoothTb(values, w) {
  let last = 0, n = 0;
  return values.map((v) => {
    if (v === null || !Number.isFinite(v)) return null;
    last = last * w + (1 - w) * v;
    n++;
    return w > 0 ? last / (1 - Math.pow(w, n)) : v;
  });
}

const scalars = {
  runs: [],       // The run names charted ("runs/5").
  data: {},       // run -> {run, keys, history: key -> {steps, values, wall_time_s}}
  charts: [],
  loading: 0,

  init() {
    $('scalars-x').addEventListener('change', () => this.render());
    $('scalars-smoothing').addEventListener('input', () => {
      $('scalars-smoothing-value').textContent = Number($('scalars-smoothing').value).toFixed(2);
      this.render();
    });
    $('scalars-runs').addEventListener('change', () => {
      const names = [...document.querySelectorAll('#scalars-runs input:checked')].map((c) => c.value);
      router.go(names.length === 1 ? `#/runs/${id(names[0])}` : `#/scalars?runs=${names.map(id).join(',')}`);
    });
  },

  // The run picker: the runs listed (newest first), the charted ones ticked.
  listRuns(runs) {
    const box = $('scalars-runs');
    const all = [...new Set([...this.runs, ...runs.map((r) => r.name)])];
    const byName = Object.fromEntries(runs.map((r) => [r.name, r]));
    box.innerHTML = all.map((n) => {
      const r = byName[n];
      return `<label><input type="checkbox" value="${esc(n)}"${this.runs.includes(n) ? ' checked' : ''}> ${esc(id(n))}` +
        `${r ? ` ${kindName(r.kind)} ${esc(r.params.track || '')}` : ''}</label>`;
    }).join('');
  },

  // Charts the metrics of `names` (run names).
  async show(names) {
    const mine = ++this.loading;
    this.runs = names;
    document.querySelectorAll('#scalars-runs input').forEach((c) => { c.checked = names.includes(c.value); });
    $('scalars-title').textContent = names.length ? `Scalars: ${names.join(', ')}` : 'Scalars (choose runs)';
    try {
      await Promise.all(names.map(async (n) => {
        const run = await api(`/api/${n}`);
        const keys = Object.keys(run.latest_metrics).sort();
        const history = {};
        await Promise.all(keys.map(async (k) => {
          history[k] = await api(`/api/${n}/metrics/${k}?max_points=2000`);
        }));
        this.data[n] = {run, keys, history};
      }));
    } catch (err) {
      if (mine === this.loading) $('scalars-error').textContent = err.message;
      return;
    }
    if (mine !== this.loading) return;
    $('scalars-error').textContent = '';
    this.render();
  },

  // The x of run r's points of `key` on the chosen axis; null for a point it cannot place.
  xs(d, key, axis) {
    const h = d.history[key];
    const env = d.history.env_steps;
    if (axis === 'wall_time') return h.wall_time_s.slice();
    if (!env || !env.steps.length) return h.steps.slice();
    if (UPDATE_KEYS.has(key)) {
      return h.wall_time_s.map((w) => interpolate(env.wall_time_s, axis === 'episode' ? env.steps : env.values, w));
    }
    return axis === 'episode' ? h.steps.slice() : h.steps.map((s) => interpolate(env.steps, env.values, s));
  },

  // The stage changes of run d as [x, stage] on the axis.
  stageMarks(d, axis) {
    const h = d.history.stage_change;
    if (!h) return [];
    const env = d.history.env_steps;
    return h.steps.map((s, i) => [axis === 'wall_time' ? h.wall_time_s[i]
      : axis === 'env_steps' && env ? interpolate(env.steps, env.values, s) : s, h.values[i]]).filter(([x]) => x !== null);
  },

  render() {
    const div = $('scalars-charts');
    div.innerHTML = '';
    this.charts = [];
    const axis = $('scalars-x').value;
    const w = Number($('scalars-smoothing').value);
    const runs = this.runs.filter((n) => this.data[n]);
    const keys = [...new Set(runs.flatMap((n) => this.data[n].keys))].filter((k) => !NOT_CHARTED.has(k)).sort();
    $('scalars-keys').textContent = keys.length ? `${keys.length} metrics: ${keys.join(', ')}` : '';
    const marks = runs.map((n, j) => ({colour: SERIES_COLOURS[j % SERIES_COLOURS.length], marks: this.stageMarks(this.data[n], axis)}));
    for (const key of keys) {
      const per = runs.filter((n) => this.data[n].history[key]).map((n) => {
        const d = this.data[n], h = d.history[key];
        const xs = this.xs(d, key, axis);
        return {name: n, xs, raw: h.values, smooth: smoothTb(h.values, w), colour: SERIES_COLOURS[runs.indexOf(n) % SERIES_COLOURS.length]};
      });
      // One x for all runs: the union, each run's values where it has them.
      const x = [...new Set(per.flatMap((p) => p.xs.filter((v) => v !== null)))].sort((a, b) => a - b);
      const at = (p, col) => { const m = new Map(p.xs.map((v, i) => [v, col[i]])); return x.map((v) => (m.has(v) ? m.get(v) : null)); };
      const columns = per.flatMap((p) => [at(p, p.raw), at(p, p.smooth)]);
      const box = document.createElement('div');
      box.className = 'scalar';
      box.id = `scalar-${key}`;
      box.dataset.key = key;
      div.appendChild(box);
      const fallback = axis !== 'wall_time' && per.some((p) => !this.data[p.name].history.env_steps);
      const xTitle = fallback ? 'step' : UPDATE_KEYS.has(key) && axis === 'episode' ? 'episode (updates placed by wall time)' : X_TITLES[axis];
      const u = new uPlot({
        title: key, width: 400, height: 210,
        scales: {x: {time: false}},
        axes: [{label: xTitle, labelSize: 18, size: 36}, {label: key, labelSize: 18, size: 60}],
        series: [{label: xTitle}, ...per.flatMap((p) => [
          {label: `${id(p.name)} raw`, stroke: p.colour, alpha: 0.25, width: 1, spanGaps: true},
          {label: id(p.name), stroke: p.colour, width: 1.8, spanGaps: true,
            points: {show: p.raw.length < 3}}])],
        plugins: [{hooks: {draw: [(uu) => {
          const ctx = uu.ctx;
          ctx.save();
          ctx.setLineDash([4, 4]);
          ctx.font = `${10 * devicePixelRatio}px sans-serif`;
          let n = 0;
          marks.forEach(({colour, marks: ms}) => ms.forEach(([mx, stage]) => {
            const px = uu.valToPos(mx, 'x', true);
            if (!(px >= uu.bbox.left && px <= uu.bbox.left + uu.bbox.width)) return;
            ctx.strokeStyle = colour;
            ctx.fillStyle = colour;
            ctx.beginPath(); ctx.moveTo(px, uu.bbox.top); ctx.lineTo(px, uu.bbox.top + uu.bbox.height); ctx.stroke();
            ctx.fillText(`stage ${stage}`, px + 3, uu.bbox.top + (12 + 12 * (n++ % 3)) * devicePixelRatio);
          }));
          ctx.restore();
        }]}}],
      }, [x, ...columns], box);
      box.dataset.points = String(x.length);
      box.dataset.xLabel = xTitle;
      box.dataset.stageMarks = String(marks.reduce((a, m) => a + m.marks.length, 0));
      box.appendChild(exportButtons(`${key}_${axis}`, () => [u, key],
          () => [[xTitle, x], ...per.flatMap((p, j) => [[`${p.name} ${key}`, columns[2 * j]], [`${p.name} ${key} smoothed`, columns[2 * j + 1]]])]));
      this.charts.push(u);
    }
    $('scalars-stages').textContent = marks.some((m) => m.marks.length) ? 'curriculum: ' + runs.map((n, j) =>
      marks[j].marks.length ? `${id(n)}: ${marks[j].marks.map(([x, s]) => `stage ${s} at ${fmt(x, axis === 'wall_time' ? 1 : 0)}`).join(', ')}` : '')
      .filter(Boolean).join('; ') : '';
  },
};
