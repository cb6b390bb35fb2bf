// The track view: a plan and laps of one track on the map (views/track_map.js) and along s
// (views/s_plots.js). Opening a lap alone adds the newest plan of its track and surface, the
// reference that Δt is measured against. Its URL (views/router.js) is #/laps/9 or #/plans/3,
// with ?with=plans/3,laps/10 for the others shown.
'use strict';

const trackView = {
  map: null,
  plots: null,
  items: [],       // [{name, kind, label, title, t, s, track, surface}]
  trackInfo: {},   // Track name -> the bridge's /api/tracks/NAME.
  opening: 0,      // Bumped per open: late answers for an older one are dropped.

  init() {
    this.map = new TrackMap($('map'), $('map-cursor'), $('map-legend'));
    this.plots = new SPlots($('s-plots'), (s) => this.map.setCursor(s));
    this.map.onHover = (s) => this.plots.setCursor(s);
    $('colour-by').addEventListener('change', () => { this.map.colourBy = $('colour-by').value; this.map.draw(); });
    $('map-export').appendChild(exportButtons('track_map', () => [$('map'), $('map-title').textContent],
        () => this.items.flatMap((it) => [[`${it.label} x_m`, it.t.x_m], [`${it.label} y_m`, it.t.y_m],
          [`${it.label} s_m`, it.s], [`${it.label} speed_mps`, it.t.speed_mps || []],
          [`${it.label} sideslip_rad`, it.t.sideslip_rad || []]])));
  },

  // The names shown, the first one first: what the URL holds.
  names() { return this.items.map((it) => it.name); },

  async track(name) {
    if (!this.trackInfo[name]) this.trackInfo[name] = await api(`/api/tracks/${encodeURIComponent(name)}`);
    return this.trackInfo[name];
  },

  async load(name) {
    const r = await api(`/api/${name}`);
    const plan = name.startsWith('plans/');
    const t = plan ? r.nodes : r.trace;
    const title = plan ? `Plan ${id(name)}: ${r.track} on ${id(r.surface)}, ${fmt(r.lap_time_s, 3)} s` +
        `${r.converged ? '' : ' (not converged)'}`
      : `Lap ${id(name)}: ${r.track} on ${id(r.surface)}, ${r.method}, ` +
        `${r.completed ? fmt(r.lap_time_s, 3) + ' s' : endReason(r.end_reason)}`;
    const label = plan ? `plan ${id(name)}` : `lap ${id(name)} (${r.method}${r.completed ? '' : ', ' + endReason(r.end_reason)})`;
    return {name, kind: plan ? 'plan' : 'lap', label, title, t, track: r.track, surface: r.surface, s: []};
  },

  // Shows `names` (plans and laps; the first gives the title and the track); a lap alone gets
  // its track's newest plan on the same surface. Returns false when an newer open overtook it.
  async open(names) {
    const mine = ++this.opening;
    try {
      const items = await Promise.all(names.map((n) => this.load(n)));
      if (mine !== this.opening) return false;
      const first = items[0];
      if (names.length === 1 && first.kind === 'lap') {
        const q = new URLSearchParams({track: first.track, surface: first.surface, page_size: '1'});
        const plans = (await api(`/api/plans?${q}`)).plans;
        if (plans.length) items.push(await this.load(plans[0].name));
      }
      const others = items.filter((it) => it.track !== first.track);
      const shown = items.filter((it) => it.track === first.track);
      let track;
      try { track = await this.track(first.track); } catch (e) { track = {name: first.track, geometry: null}; }
      if (mine !== this.opening) return false;
      for (const it of shown) it.s = unwrapS(it.t.s_m || [], track.length_m, track.closed);
      this.items = shown;
      $('map-title').textContent = first.title;
      $('track-note').textContent = others.length ? `not shown (another track): ${others.map((it) => it.name).join(', ')}` : '';
      $('track-info').textContent = `${first.track}: ${track.length_m ? fmt(track.length_m, 1) + ' m, ' : ''}` +
          `${track.closed ? 'closed' : 'open'}${track.geometry_source ? `, edges from ${track.geometry_source}` : ''}`;
      this.map.set(track, shown);
      this.plots.set(shown);
      return true;
    } catch (err) {
      if (mine === this.opening) $('map-title').textContent = `${names.join(', ')}: ${err.message}`;
      return false;
    }
  },

  clear() {
    ++this.opening;
    this.items = [];
    this.map.clear();
    this.plots.clear();
    $('map-title').textContent = 'Track view (select a plan, a lap, or a plan or evaluate job)';
    $('track-info').textContent = '';
    $('track-note').textContent = '';
  },
};
