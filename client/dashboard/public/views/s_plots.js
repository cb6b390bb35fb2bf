// Plots along s (distance along the track, m): speed, sideslip, steer, throttle, lateral offset
// and the time gained or lost against the plan, Δt(s) = t_lap(s) - t_plan(s) (both interpolated
// on s, from where the lap starts), a plan and laps overlaid on one grid of s. The cursor is
// shared by the plots (uPlot's sync) and with the track map (views/track_map.js).
'use strict';

// The plots: title, y-axis title, the column of an item ({t, s}); null where it has none.
const S_PLOTS = [
  {key: 'speed', title: 'Speed', y: 'speed (m/s)', column: (t) => t.speed_mps},
  {key: 'sideslip', title: 'Sideslip β', y: 'sideslip (°)', column: (t) => t.sideslip_rad && t.sideslip_rad.map((v) => v * DEG)},
  {key: 'steer', title: 'Steer', y: 'steer (°)', column: (t) => t.steer_rad && t.steer_rad.map((v) => v * DEG)},
  {key: 'throttle', title: 'Throttle (laps: the action; plans have none)', y: 'throttle action', column: (t) => t.throttle_action},
  {key: 'offset', title: 'Lateral offset (left positive)', y: 'offset (m)', column: (t) => t.offset_m},
  {key: 'dt', title: 'Time against the plan (positive: slower)', y: 'Δt (s)', column: null},
];

// s of each row, made increasing: a closed track's lap that crosses the line goes on past its
// length instead of back to 0, and one that starts just behind the line starts below 0.
function unwrapS(s, length, closed) {
  const out = [];
  let shift = closed && length && s.length && s[0] > length / 2 ? -length : 0;
  for (let i = 0; i < s.length; i++) {
    if (i && closed && length && s[i] - s[i - 1] < -length / 2) shift += length;
    const v = s[i] + shift;
    out.push(i ? Math.max(v, out[i - 1]) : v);
  }
  return out;
}

class SPlots {
  // div: where the plots go; onCursor(s): the cursor moved to s (m), null when it left.
  constructor(div, onCursor) {
    this.div = div;
    this.onCursor = onCursor;
    this.charts = [];
    this.grid = [];
    this.items = [];
  }

  clear() {
    this.div.innerHTML = '';
    this.charts = [];
  }

  // The rows of each plot: the grid of s and one column per item (Δt: per lap).
  data(items) {
    const smax = maxOf(items.map((it) => it.s[it.s.length - 1]));
    const smin = Math.min(0, minOf(items.map((it) => it.s[0])));
    const ds = Math.max(0.25, (smax - smin) / 2000);
    const grid = [];
    for (let s = smin; s <= smax + 1e-9; s += ds) grid.push(Math.round(s * 1000) / 1000);
    const plan = items.find((it) => it.kind === 'plan');
    const out = {};
    for (const p of S_PLOTS) {
      if (p.key === 'dt') {
        const laps = items.filter((it) => it !== plan);
        out.dt = {names: plan ? laps.map((it) => it.label) : [], columns: plan ? laps.map((it) => {
          const s0 = it.s[0];
          const tl0 = interpolate(it.s, it.t.time_s, s0), tp0 = interpolate(plan.s, plan.t.time_s, s0);
          return grid.map((s) => {
            const tl = interpolate(it.s, it.t.time_s, s), tp = interpolate(plan.s, plan.t.time_s, s);
            return tl === null || tp === null || tp0 === null ? null : tl - tl0 - (tp - tp0);
          });
        }) : []};
        continue;
      }
      out[p.key] = {names: items.map((it) => it.label), columns: items.map((it) => {
        const col = p.column(it.t);
        return col ? grid.map((s) => interpolate(it.s, col, s)) : grid.map(() => null);
      })};
    }
    return {grid, out, plan};
  }

  set(items) {
    this.clear();
    this.items = items;
    if (!items.length) return;
    const {grid, out, plan} = this.data(items);
    this.grid = grid;
    const width = Math.max(360, Math.min(560, this.div.clientWidth / 2 - 20 || 460));
    for (const p of S_PLOTS) {
      const d = out[p.key];
      const box = document.createElement('div');
      box.className = 's-plot';
      box.id = `s-plot-${p.key}`;
      this.div.appendChild(box);
      const colourOf = (j) => (p.key === 'dt' ? SERIES_COLOURS[(items.indexOf(items.filter((it) => it !== plan)[j]) +
        SERIES_COLOURS.length) % SERIES_COLOURS.length] : SERIES_COLOURS[j % SERIES_COLOURS.length]);
      const u = new uPlot({
        title: p.title, width, height: 170,
        cursor: {sync: {key: 's-track'}, drag: {x: true, y: false}},
        scales: {x: {time: false}},
        axes: [{label: 's (m)', labelSize: 18, size: 36}, {label: p.y, labelSize: 18, size: 56}],
        series: [{label: 's (m)'}, ...d.names.map((name, j) => ({label: name, stroke: colourOf(j), width: 1.5, spanGaps: false}))],
        hooks: {setCursor: [(uu) => {
          const i = uu.cursor.idx;
          this.onCursor(i === null || i === undefined ? null : grid[i]);
        }]},
      }, [grid, ...d.columns], box);
      box.dataset.series = String(d.names.length);
      box.dataset.xLabel = 's (m)';
      if (p.key === 'dt' && !plan) {
        box.insertAdjacentHTML('beforeend', '<div class="caption">no plan of this track to compare with</div>');
      }
      box.appendChild(exportButtons(`${p.key}_along_s`, () => [u, p.title],
          () => [['s_m', grid], ...d.names.map((n, j) => [`${n} ${p.y}`, d.columns[j]])]));
      this.charts.push(u);
    }
  }

  // Moves every plot's cursor to s (from the map).
  setCursor(s) {
    for (const u of this.charts) {
      if (s === null) continue;
      const left = u.valToPos(s, 'x');
      if (Number.isFinite(left)) u.setCursor({left, top: u.over.clientHeight / 2});
    }
  }
}
