// Deep links: the URL's hash names what the page shows — #/jobs/3, #/runs/5 (its scalars),
// #/scalars?runs=3,5, #/laps/9, #/plans/3 (the track view, ?with=plans/3,laps/10 for the others
// overlaid), #/compare?runs=3,5, #/studies (the list and the new-study form), #/studies/4. A view
// changes the hash as the user navigates (a new history entry), and the page follows the hash,
// so back and forward and a pasted link all land there.
'use strict';

const router = {
  routes: [],  // [[RegExp on the path, handler(match, params)]]

  // Registers a handler for paths matching `pattern` ("/laps/(\\d+)").
  on(pattern, handler) { this.routes.push([new RegExp(`^${pattern}$`), handler]); },

  // Goes to `hash` ("#/laps/9"): a history entry, then the route runs (hashchange).
  go(hash) {
    if (location.hash === hash) return;
    location.hash = hash;
  },

  // Shows what the current hash names; an unknown one is left alone.
  route() {
    const hash = decodeURIComponent(location.hash.replace(/^#/, ''));
    const [p, query] = hash.split('?');
    const params = new URLSearchParams(query || '');
    for (const [re, handler] of this.routes) {
      const m = p.match(re);
      if (m) { handler(m, params); return; }
    }
  },

  start() {
    window.addEventListener('hashchange', () => this.route());
    this.route();
  },
};
