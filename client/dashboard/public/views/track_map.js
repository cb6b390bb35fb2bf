// The track map: a track's boundaries, centreline, start/finish line, driving direction and a
// metre scale bar, drawn to an equal aspect ratio and fitted to the track (never to a crashed
// lap's arc); over it a plan and laps of that track coloured by speed or sideslip, with the car
// drawn as a rectangle oriented by yaw where |sideslip| > 15° (the paper's planning figure); and
// a cursor at a distance s along the track, shared with the plots along s (views/s_plots.js).
//
// The canvas says what it drew in data attributes, for the browser test: data-points (rows of
// the first item's trace), data-boundary-points (left and right edge points), data-scale-bar
// ("20 m"), data-cars (car rectangles), data-fit ("track", or "items" when the track's geometry
// is unknown and the items' derived centreline stands in).
'use strict';

const CAR_LENGTH_M = 4.4;  // Body length drawn (wheelbase 2.8 m, sim/vehicle.h, plus overhangs).
const CAR_WIDTH_M = 1.8;   // VehicleParams::width_m.
const CAR_SIDESLIP_DEG = 15;

// The centreline a trace implies, where the track's own is unknown: each point moved back by
// its offset along the centreline's left normal (heading = yaw - heading error).
function derivedCentreline(t) {
  const n = (t.x_m || []).length;
  if (!t.offset_m || !t.yaw_rad || !t.heading_error_rad) return {x_m: t.x_m || [], y_m: t.y_m || []};
  const x = [], y = [];
  for (let i = 0; i < n; i++) {
    const th = t.yaw_rad[i] - t.heading_error_rad[i];
    x.push(t.x_m[i] + t.offset_m[i] * Math.sin(th));
    y.push(t.y_m[i] - t.offset_m[i] * Math.cos(th));
  }
  return {x_m: x, y_m: y};
}

// Left and right edges of a centreline with free widths: c ± w n, n the left unit normal.
function trackEdges(g, closed) {
  const n = g.x_m.length;
  const left = [], right = [];
  for (let i = 0; i < n; i++) {
    const a = closed ? (i - 1 + n) % n : Math.max(0, i - 1), b = closed ? (i + 1) % n : Math.min(n - 1, i + 1);
    let tx = g.x_m[b] - g.x_m[a], ty = g.y_m[b] - g.y_m[a];
    const len = Math.hypot(tx, ty) || 1;
    tx /= len; ty /= len;
    left.push([g.x_m[i] - ty * g.width_left_m[i], g.y_m[i] + tx * g.width_left_m[i]]);
    right.push([g.x_m[i] + ty * g.width_right_m[i], g.y_m[i] - tx * g.width_right_m[i]]);
  }
  return {left, right};
}

// 1, 2 or 5 times a power of ten, at most `max`.
function niceLength(max) {
  const p = Math.pow(10, Math.floor(Math.log10(max)));
  return [5, 2, 1].map((k) => k * p).find((v) => v <= max) || p;
}

class TrackMap {
  // canvas: the map; overlay: a canvas of the same size above it for the cursor; legend: a div.
  constructor(canvas, overlay, legend) {
    this.canvas = canvas;
    this.overlay = overlay;
    this.legend = legend;
    this.colourBy = 'speed';
    this.track = null;   // {name, closed, geometry, geometry_source}
    this.items = [];     // [{name, kind, label, t, s}] (views/track_view.js)
    this.frame = null;
    this.onHover = null;  // Called with s (m) when the pointer is over the map.
    this.cursorS = null;
    canvas.addEventListener('mousemove', (e) => this.hover(e));
    overlay.addEventListener('mousemove', (e) => this.hover(e));
  }

  clear() {
    this.track = null;
    this.items = [];
    this.draw();
  }

  set(track, items) {
    this.track = track;
    this.items = items;
    this.draw();
  }

  // The value coloured, per item: speed (m/s) or sideslip (°), and the scale over all items.
  scale() {
    const values = this.items.map((it) => (this.colourBy === 'speed' ? (it.t.speed_mps || [])
      : (it.t.sideslip_rad || []).map((b) => b * DEG)));
    const all = values.flat();
    if (this.colourBy === 'speed') {
      const lo = minOf(all), hi = maxOf(all);
      return {values, colour: (v) => speedColour(v, lo, hi), lo, hi, label: 'speed (m/s)'};
    }
    const lim = Math.max(1, ...all.map(Math.abs).filter(Number.isFinite));
    return {values, colour: (v) => divergingColour(v, lim), lo: -lim, hi: lim, label: 'sideslip (°)'};
  }

  draw() {
    const c = this.canvas;
    const ctx = c.getContext('2d');
    ctx.clearRect(0, 0, c.width, c.height);
    this.overlay.getContext('2d').clearRect(0, 0, c.width, c.height);
    c.dataset.points = String(this.items.length ? (this.items[0].t.x_m || []).length : 0);
    c.dataset.boundaryPoints = '0';
    c.dataset.scaleBar = '';
    c.dataset.cars = '0';
    c.dataset.fit = '';
    this.legend.innerHTML = '';
    this.frame = null;
    const g = this.track && this.track.geometry;
    const closed = Boolean(this.track && this.track.closed);
    const edges = g ? trackEdges(g, closed) : null;
    // The centreline: the track's own, else derived from the first plan (it covers the lap),
    // else from the first item.
    const source = this.items.find((it) => it.kind === 'plan') || this.items[0];
    const centre = g || (source ? derivedCentreline(source.t) : null);
    if (!centre || centre.x_m.length < 2) return;
    // Fit to the track: its edges, or every item's derived centreline.
    const pts = edges ? [...edges.left, ...edges.right]
      : this.items.flatMap((it) => { const d = derivedCentreline(it.t); return d.x_m.map((x, i) => [x, d.y_m[i]]); });
    const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
    const minX = minOf(xs), maxX = maxOf(xs), minY = minOf(ys), maxY = maxOf(ys);
    const pad = 24;
    const k = Math.min((c.width - 2 * pad) / (maxX - minX || 1), (c.height - 2 * pad) / (maxY - minY || 1));
    const ox = (c.width - k * (maxX - minX)) / 2, oy = (c.height - k * (maxY - minY)) / 2;
    const px = (x) => ox + k * (x - minX), py = (y) => c.height - (oy + k * (y - minY));
    this.frame = {px, py, k};
    c.dataset.fit = edges ? 'track' : 'items';

    const path = (points, close) => {
      points.forEach(([x, y], i) => (i ? ctx.lineTo(px(x), py(y)) : ctx.moveTo(px(x), py(y))));
      if (close) ctx.closePath();
    };
    if (edges) {
      // The road: between the two edges, light grey.
      ctx.beginPath();
      if (closed) { path(edges.left, true); path(edges.right, true); } else { path([...edges.left, ...edges.right.slice().reverse()], true); }
      ctx.fillStyle = '#eceff1';
      ctx.fill('evenodd');
      ctx.strokeStyle = '#37474f';
      ctx.lineWidth = 1.5;
      for (const side of [edges.left, edges.right]) { ctx.beginPath(); path(side, closed); ctx.stroke(); }
      c.dataset.boundaryPoints = String(edges.left.length + edges.right.length);
    }
    const cpts = centre.x_m.map((x, i) => [x, centre.y_m[i]]);
    ctx.beginPath();
    path(cpts, closed && Boolean(g));
    ctx.setLineDash([6, 5]);
    ctx.strokeStyle = '#90a4ae';
    ctx.lineWidth = 1;
    ctx.stroke();
    ctx.setLineDash([]);

    // Start/finish: across the track at the first centreline point, black and white.
    const tangent = (i) => {
      const j = Math.min(cpts.length - 1, i + 1), h = Math.max(0, i - 1);
      const tx = cpts[j][0] - cpts[h][0], ty = cpts[j][1] - cpts[h][1];
      const len = Math.hypot(tx, ty) || 1;
      return [tx / len, ty / len];
    };
    const [t0x, t0y] = tangent(0);
    const wl = g ? g.width_left_m[0] : 4, wr = g ? g.width_right_m[0] : 4;
    const a = [cpts[0][0] - t0y * wl, cpts[0][1] + t0x * wl], b = [cpts[0][0] + t0y * wr, cpts[0][1] - t0x * wr];
    ctx.lineWidth = 5;
    ctx.strokeStyle = '#000';
    ctx.beginPath(); ctx.moveTo(px(a[0]), py(a[1])); ctx.lineTo(px(b[0]), py(b[1])); ctx.stroke();
    ctx.strokeStyle = '#fff';
    ctx.setLineDash([3, 3]);
    ctx.beginPath(); ctx.moveTo(px(a[0]), py(a[1])); ctx.lineTo(px(b[0]), py(b[1])); ctx.stroke();
    ctx.setLineDash([]);
    ctx.fillStyle = '#000';
    ctx.font = '11px sans-serif';
    ctx.fillText('start/finish', px(a[0]) + 6, py(a[1]) - 6);

    // The driving direction: an arrow along the centreline a little after the start.
    let along = 0, ia = 1;
    let total = 0;
    for (let i = 1; i < cpts.length; i++) total += Math.hypot(cpts[i][0] - cpts[i - 1][0], cpts[i][1] - cpts[i - 1][1]);
    const want = Math.min(30, 0.05 * total);
    while (ia < cpts.length - 1 && along < want) {
      along += Math.hypot(cpts[ia][0] - cpts[ia - 1][0], cpts[ia][1] - cpts[ia - 1][1]);
      ia++;
    }
    const [tx, ty] = tangent(ia);
    const ax = px(cpts[ia][0]), ay = py(cpts[ia][1]);
    const sx = tx, sy = -ty;  // Screen y points down.
    ctx.fillStyle = '#2e7d32';
    ctx.beginPath();
    ctx.moveTo(ax + 14 * sx, ay + 14 * sy);
    ctx.lineTo(ax - 8 * sx - 7 * sy, ay - 8 * sy + 7 * sx);
    ctx.lineTo(ax - 8 * sx + 7 * sy, ay - 8 * sy - 7 * sx);
    ctx.closePath();
    ctx.fill();
    c.dataset.direction = `${tx.toFixed(3)},${ty.toFixed(3)}`;

    // The items, coloured on one scale; the first plan thicker, under the laps.
    const sc = this.scale();
    let cars = 0;
    const order = this.items.map((it, j) => j).sort((i, j) => (this.items[j].kind === 'plan') - (this.items[i].kind === 'plan'));
    for (const j of order) {
      const it = this.items[j], v = sc.values[j];
      const x = it.t.x_m || [], y = it.t.y_m || [];
      ctx.lineWidth = it.kind === 'plan' ? 5 : 2.5;
      ctx.lineCap = 'round';
      for (let i = 1; i < Math.min(x.length, v.length); i++) {
        ctx.strokeStyle = sc.colour(v[i]);
        ctx.beginPath();
        ctx.moveTo(px(x[i - 1]), py(y[i - 1]));
        ctx.lineTo(px(x[i]), py(y[i]));
        ctx.stroke();
      }
      cars += this.drawCars(ctx, it);
    }
    c.dataset.cars = String(cars);

    // The scale bar: a round length near a fifth of the width, bottom left.
    const metres = niceLength((0.2 * c.width) / k);
    const bx = 12, by = c.height - 12;
    ctx.strokeStyle = '#000';
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(bx, by - 4); ctx.lineTo(bx, by); ctx.lineTo(bx + metres * k, by); ctx.lineTo(bx + metres * k, by - 4);
    ctx.stroke();
    ctx.fillStyle = '#000';
    ctx.fillText(`${metres} m`, bx + metres * k / 2 - 10, by - 6);
    c.dataset.scaleBar = `${metres} m`;
    this.drawLegend(sc);
    this.drawCursor();
  }

  // Rectangles of the car, oriented by yaw, where |sideslip| > 15°, one per car length or more.
  drawCars(ctx, it) {
    const {px, py, k} = this.frame;
    const t = it.t, x = t.x_m || [], y = t.y_m || [], beta = t.sideslip_rad || [], yaw = t.yaw_rad || [];
    if (!yaw.length) return 0;
    let last = -Infinity, count = 0;
    for (let i = 0; i < x.length; i++) {
      if (!(Math.abs(beta[i] * DEG) > CAR_SIDESLIP_DEG) || it.s[i] - last < 2 * CAR_LENGTH_M) continue;
      last = it.s[i];
      ctx.save();
      ctx.translate(px(x[i]), py(y[i]));
      ctx.rotate(-yaw[i]);
      ctx.fillStyle = 'rgba(255,255,255,0.8)';
      ctx.strokeStyle = '#000';
      ctx.lineWidth = 1;
      const l = Math.max(8, CAR_LENGTH_M * k), w = Math.max(4, CAR_WIDTH_M * k);
      ctx.fillRect(-l / 2, -w / 2, l, w);
      ctx.strokeRect(-l / 2, -w / 2, l, w);
      ctx.beginPath();  // The nose.
      ctx.moveTo(l / 2, -w / 2); ctx.lineTo(l / 2 - w / 2, 0); ctx.lineTo(l / 2, w / 2);
      ctx.stroke();
      ctx.restore();
      count++;
    }
    return count;
  }

  drawLegend(sc) {
    const stops = [0, 0.25, 0.5, 0.75, 1].map((f) => sc.colour(sc.lo + f * (sc.hi - sc.lo)));
    const items = this.items.map((it) => `<span class="item ${it.kind}">${esc(it.label)}</span>`).join(' · ');
    this.legend.innerHTML = `<span class="scale-label">${esc(sc.label)}</span> ${fmt(sc.lo, 1)}
      <span class="gradient" style="background:linear-gradient(to right, ${stops.join(',')})"></span> ${fmt(sc.hi, 1)}
      · car drawn where |β| &gt; ${CAR_SIDESLIP_DEG}° · <span class="items">${items}</span>
      ${this.track && !this.track.geometry ? ` · <span class="note">the edges of ${esc(this.track.name)} are not known to the dashboard: the centreline is derived from the trace</span>` : ''}`;
  }

  // The point at s on each item, marked on the overlay canvas.
  setCursor(s) {
    this.cursorS = s;
    this.drawCursor();
  }

  drawCursor() {
    const ctx = this.overlay.getContext('2d');
    ctx.clearRect(0, 0, this.overlay.width, this.overlay.height);
    this.overlay.dataset.cursor = '';
    if (this.cursorS === null || !this.frame) return;
    const {px, py} = this.frame;
    const marked = [];
    this.items.forEach((it, j) => {
      const x = interpolate(it.s, it.t.x_m, this.cursorS), y = interpolate(it.s, it.t.y_m, this.cursorS);
      if (x === null || y === null) return;
      ctx.beginPath();
      ctx.arc(px(x), py(y), 6, 0, 2 * Math.PI);
      ctx.lineWidth = 2;
      ctx.strokeStyle = SERIES_COLOURS[j % SERIES_COLOURS.length];
      ctx.stroke();
      marked.push(it.name);
    });
    this.overlay.dataset.cursor = `${this.cursorS.toFixed(1)} m: ${marked.join(' ')}`;
  }

  // The pointer over the map: the s of the nearest point of the first item.
  hover(e) {
    if (!this.frame || !this.items.length || !this.onHover) return;
    const r = this.canvas.getBoundingClientRect();
    const mx = ((e.clientX - r.left) * this.canvas.width) / r.width, my = ((e.clientY - r.top) * this.canvas.height) / r.height;
    const it = this.items[0];
    let best = -1, bestD = 400;  // Within 20 px.
    for (let i = 0; i < it.s.length; i++) {
      const d = (this.frame.px(it.t.x_m[i]) - mx) ** 2 + (this.frame.py(it.t.y_m[i]) - my) ** 2;
      if (d < bestD) { bestD = d; best = i; }
    }
    if (best >= 0) this.onHover(it.s[best]);
  }
}
