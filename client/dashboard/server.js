#!/usr/bin/env node
// The driftlab dashboard: a thin bridge from the gRPC API (proto/driftlab/v1) to HTTP. JSON for
// queries, Server-Sent Events for live updates, and the static page in public/. It holds no
// planning, simulation or training logic and validates nothing the server validates.
//
//   node server.js [--grpc 127.0.0.1:50051] [--listen 127.0.0.1:8080]
//                  [--proto PATH] [--googleapis DIR]
//                  [--ca FILE | --tls] [--client-cert FILE --client-key FILE]
//                  [--tls-server-name NAME] [--token-file FILE]
//
// Prints "dashboard: http://HOST:PORT/" when it listens (port 0 picks a free one).
//
// TLS and tokens towards driftlabd (docs/clients.md, "TLS and tokens"), each flag over its
// environment variable: --grpc ($DRIFTLAB_SERVER), --ca ($DRIFTLAB_CA: PEM of the CA to trust;
// turns TLS on), --tls ($DRIFTLAB_TLS=1: the system's roots), --client-cert/--client-key
// ($DRIFTLAB_CLIENT_CERT/_KEY: mutual TLS), --tls-server-name ($DRIFTLAB_TLS_SERVER_NAME),
// --token-file ($DRIFTLAB_TOKEN_FILE; or the token itself in $DRIFTLAB_TOKEN; no --token flag:
// argv shows in ps). The token goes as "authorization: Bearer TOKEN" metadata on every gRPC call
// the bridge makes and never to the browser: every page user acts with the token's scope, so the
// page stays on loopback unless --listen says otherwise (with a warning when it holds a token).
//
// URLs mirror resource names: GET /api/jobs/3 is GetJob("jobs/3"), GET /api/plans/2 is
// GetPlan("plans/2"), GET /api/surfaces/gravel is GetSurface("surfaces/gravel"), GET
// /api/studies/4 is GetStudy("studies/4"), so the page turns any name the API returns into a URL
// by prefixing /api/. The lists of laps and plans take ?surface=gravel (or surfaces/gravel) as a
// filter. Actions are POSTs to the resource's URL + /VERB: /api/jobs/3/cancel,
// /api/studies/4/cancel, /api/studies/4/resume.
// Messages are JSON as @grpc/proto-loader gives them (field names as in the proto, enums as
// their names, int64 as numbers, Timestamps as {seconds, nanos}); a Trace becomes
// {column: [values]}. NaN and infinities become null. Errors are
// {error, code, field_violations: [{field, description}]} with the gRPC status mapped to an
// HTTP status; field_violations come from the google.rpc.BadRequest in the status details.
'use strict';

const http = require('http');
const fs = require('fs');
const path = require('path');
const url = require('url');
const grpc = require('@grpc/grpc-js');
const protoLoader = require('@grpc/proto-loader');
const protobuf = require('protobufjs');

function arg(name, def) {
  const i = process.argv.indexOf('--' + name);
  return i > 0 && i + 1 < process.argv.length ? process.argv[i + 1] : def;
}
function die(message) {
  console.error(`dashboard: ${message}`);
  process.exit(2);
}
if (process.argv.includes('--token')) {
  die('there is no --token flag (a command line shows in ps): put the token in DRIFTLAB_TOKEN, ' +
      'or in a file for --token-file FILE');
}
const env = (name) => process.env[name] || undefined;  // An empty variable is an unset one.
const GRPC_TARGET = arg('grpc', env('DRIFTLAB_SERVER') || '127.0.0.1:50051');
const LISTEN = arg('listen', '127.0.0.1:8080');

// Whether a gRPC target or a listen address names this machine (localhost, 127/8, ::1, unix:).
function isLoopback(target) {
  let t = target;
  if (/^unix(-abstract)?:/.test(t)) return true;
  if (t.startsWith('dns://')) t = t.slice(6).split('/').slice(1).join('/');
  else t = t.replace(/^(dns|ipv4|ipv6):/, '');
  t = t.split(',')[0];
  let host;
  if (t.startsWith('[')) host = t.slice(1).split(']')[0];
  else if ((t.match(/:/g) || []).length === 1) host = t.split(':')[0];
  else host = t;
  host = host.toLowerCase();
  return host === 'localhost' || host === '::1' || host === '0:0:0:0:0:0:0:1' || host.startsWith('127.');
}

// A file named by a flag or a variable; exits naming both when it cannot be read.
function readSetting(flag, variable, what) {
  const file = arg(flag, env(variable));
  if (file === undefined) return {};
  const source = process.argv.includes('--' + flag) ? '--' + flag : variable;
  try {
    return {file, source, data: fs.readFileSync(file)};
  } catch (e) {
    return die(`${source}: cannot read the ${what} ${file}: ${e.code === 'ENOENT' ? 'no such file' : e.message}`);
  }
}

// The connection to driftlabd: TLS credentials, the token, the channel options.
function connection() {
  const tlsWord = (env('DRIFTLAB_TLS') || '').toLowerCase();
  if (!['', '0', '1', 'true', 'false', 'yes', 'no', 'on', 'off'].includes(tlsWord)) {
    die(`DRIFTLAB_TLS: '${process.env.DRIFTLAB_TLS}' is not 1 or 0`);
  }
  let tls = process.argv.includes('--tls') || ['1', 'true', 'yes', 'on'].includes(tlsWord);
  const ca = readSetting('ca', 'DRIFTLAB_CA', 'CA file');
  if (ca.data && !ca.data.includes('-----BEGIN CERTIFICATE-----')) {
    die(`${ca.source}: ${ca.file} holds no PEM certificate (-----BEGIN CERTIFICATE-----)`);
  }
  const cert = readSetting('client-cert', 'DRIFTLAB_CLIENT_CERT', 'client certificate');
  const key = readSetting('client-key', 'DRIFTLAB_CLIENT_KEY', 'client key');
  if (!cert.data !== !key.data) {
    die(cert.data ? `${cert.source} needs a key as well (--client-key or DRIFTLAB_CLIENT_KEY)`
      : `${key.source} needs a certificate as well (--client-cert or DRIFTLAB_CLIENT_CERT)`);
  }
  tls = tls || Boolean(ca.data) || Boolean(cert.data);
  const serverName = arg('tls-server-name', env('DRIFTLAB_TLS_SERVER_NAME'));

  // The token: --token-file, else DRIFTLAB_TOKEN, else DRIFTLAB_TOKEN_FILE.
  let token;
  let tokenSource;
  const tokenFile = arg('token-file', env('DRIFTLAB_TOKEN') ? undefined : env('DRIFTLAB_TOKEN_FILE'));
  if (tokenFile !== undefined) {
    tokenSource = process.argv.includes('--token-file') ? '--token-file' : 'DRIFTLAB_TOKEN_FILE';
    let text;
    try {
      text = fs.readFileSync(tokenFile, 'utf8');
    } catch (e) {
      die(`${tokenSource}: cannot read the token file ${tokenFile}: ${e.code === 'ENOENT' ? 'no such file' : e.message}`);
    }
    token = text.split('\n')[0].trim();
    if (!token) die(`${tokenSource}: the first line of ${tokenFile} is empty (it holds the token)`);
    const mode = fs.statSync(tokenFile).mode & 0o777;
    if (mode & 0o077) {
      console.error(`dashboard: warning: the token file ${tokenFile} is open to group or others ` +
          `(mode ${mode.toString(8).padStart(3, '0')}); chmod 600 ${tokenFile}`);
    }
  } else if (env('DRIFTLAB_TOKEN')) {
    token = process.env.DRIFTLAB_TOKEN.trim();
    tokenSource = 'DRIFTLAB_TOKEN';
    if (!token) die('DRIFTLAB_TOKEN holds only blanks');
  }
  if (token !== undefined && !/^[\x21-\x7e]+$/.test(token)) {
    die(`${tokenSource}: the token holds a blank or a non-ASCII character`);
  }
  if (token && !tls && !isLoopback(GRPC_TARGET)) {
    console.error(`dashboard: warning: the token goes to ${GRPC_TARGET} in clear text (no TLS); ` +
        'give --ca FILE or --tls');
  }
  const options = {'grpc.max_receive_message_length': 64 << 20};
  if (tls && serverName) options['grpc.ssl_target_name_override'] = serverName;
  const credentials = tls ? grpc.credentials.createSsl(ca.data || null, key.data || null, cert.data || null)
    : grpc.credentials.createInsecure();
  return {tls, ca, serverName, token, tokenSource, options, credentials};
}

const PROTO = arg('proto', path.join(__dirname, '..', '..', 'proto', 'driftlab', 'v1', 'driftlab.proto'));
// google/rpc/{status,error_details}.proto (Debian's golang-github-gogo-googleapis-dev);
// google/protobuf/*.proto come with protobufjs.
const GOOGLEAPIS = arg('googleapis', process.env.DRIFTLAB_GOOGLEAPIS_DIR ||
    '/usr/share/gocode/src/github.com/gogo/googleapis');
if (!fs.existsSync(path.join(GOOGLEAPIS, 'google', 'rpc', 'status.proto'))) {
  console.error(`dashboard: no google/rpc/status.proto under ${GOOGLEAPIS} ` +
      '(install golang-github-gogo-googleapis-dev or pass --googleapis DIR)');
  process.exit(2);
}

const def = protoLoader.loadSync(PROTO, {keepCase: true, longs: Number, enums: String, defaults: true,
  oneofs: true, includeDirs: [GOOGLEAPIS]});
const v1 = grpc.loadPackageDefinition(def).driftlab.v1;
const CONN = connection();
const opts = CONN.options;
const creds = CONN.credentials;
// The metadata of every call: the token, when there is one. Sent per call rather than as call
// credentials, which grpc-js refuses on an insecure channel (a token to loopback over plain TCP
// is allowed).
function callMetadata() {
  const md = new grpc.Metadata();
  if (CONN.token) md.set('authorization', `Bearer ${CONN.token}`);
  return md;
}
const jobs = new v1.JobService(GRPC_TARGET, creds, opts);
const runs = new v1.RunService(GRPC_TARGET, creds, opts);
const plans = new v1.PlanService(GRPC_TARGET, creds, opts);
const laps = new v1.LapService(GRPC_TARGET, creds, opts);
const tracks = new v1.TrackService(GRPC_TARGET, creds, opts);
const surfaces = new v1.SurfaceService(GRPC_TARGET, creds, opts);
const info = new v1.InfoService(GRPC_TARGET, creds, opts);
const studies = new v1.StudyService(GRPC_TARGET, creds, opts);

// The error model's messages, to read grpc-status-details-bin.
const rpcRoot = new protobuf.Root();
rpcRoot.resolvePath = (origin, target) => (target.startsWith('google/protobuf/') ? target : path.join(GOOGLEAPIS, target));
rpcRoot.loadSync(['google/rpc/status.proto', 'google/rpc/error_details.proto'], {keepCase: true});
const RpcStatus = rpcRoot.lookupType('google.rpc.Status');
const BadRequest = rpcRoot.lookupType('google.rpc.BadRequest');

const HTTP_STATUS = {1: 499, 3: 400, 4: 504, 5: 404, 6: 409, 7: 403, 8: 429, 9: 409, 10: 409, 11: 400,
  12: 501, 14: 503, 16: 401};

function call(client, method, req) {
  return new Promise((resolve, reject) => {
    client[method](req, callMetadata(), {deadline: Date.now() + 30000},
        (err, resp) => (err ? reject(err) : resolve(resp)));
  });
}

// Calls a List method page by page while it returns a next_page_token, up to `limit` items.
async function listAll(client, method, req, field, limit = 5000) {
  const items = [];
  let token = '';
  do {
    const r = await call(client, method, {...req, page_token: token});
    items.push(...r[field]);
    token = r.next_page_token;
  } while (token && items.length < limit);
  return items;
}

function sendJson(res, status, body) {
  res.writeHead(status, {'Content-Type': 'application/json', 'Cache-Control': 'no-store'});
  res.end(JSON.stringify(body));
}

// The field violations of the google.rpc.BadRequest in a gRPC error's status details, if any.
function fieldViolations(err) {
  const out = err.violations ? [...err.violations] : [];
  const bin = err.metadata && err.metadata.get('grpc-status-details-bin');
  if (!bin || !bin.length) return out;
  try {
    const status = RpcStatus.decode(bin[0]);
    for (const any of status.details) {
      if (any.type_url.endsWith('/google.rpc.BadRequest')) {
        for (const v of BadRequest.decode(any.value).field_violations) out.push({field: v.field, description: v.description});
      }
    }
  } catch (e) { /* not a google.rpc.Status: the message alone */ }
  return out;
}

// What to do about a refused token or a failed TLS handshake (for the dashboard's operator:
// the page shows it); '' otherwise.
function hint(err) {
  if (err.code === grpc.status.UNAUTHENTICATED) {
    return CONN.token ? `the dashboard's token (${CONN.tokenSource}) was refused`
      : 'the server wants a token: start the dashboard with DRIFTLAB_TOKEN or --token-file FILE';
  }
  if (err.code === grpc.status.PERMISSION_DENIED) {
    return `the dashboard's token (${CONN.tokenSource}) lacks the scope for this (read < run < admin)`;
  }
  if (err.code === grpc.status.UNAVAILABLE && CONN.tls && /ssl|handshake|certificate|tls/i.test(String(err.details))) {
    return `TLS failed: the server's certificate must be signed by ${CONN.ca.file ? 'the CA in ' + CONN.ca.file : "a CA of the system's roots"}` +
      ` and name ${CONN.serverName || 'the host of ' + GRPC_TARGET} (--tls-server-name overrides it)`;
  }
  return '';
}

// An error for the browser. Never the token: a message that holds it (it should not) has it
// blotted out.
function errorBody(err) {
  const scrub = (text) => (CONN.token ? text.split(CONN.token).join('[token]') : text);
  if (err.code === undefined) return {error: scrub(String(err.message || err)), code: 2, field_violations: []};
  const body = {error: scrub(err.details || String(err)), code: err.code, field_violations: fieldViolations(err)};
  const h = hint(err);
  if (h) body.hint = h;
  return body;
}

function fail(res, err) {
  if (res.headersSent) { res.end(); return; }
  sendJson(res, HTTP_STATUS[err.code] || (err.code === undefined ? 500 : 502), errorBody(err));
}

// A Trace message as {column: [values]}.
function traceColumns(trace) {
  const out = {};
  if (!trace) return out;
  trace.columns.forEach((name, c) => { out[name] = trace.values.slice(c * trace.rows, (c + 1) * trace.rows); });
  return out;
}

function readBody(req) {
  return new Promise((resolve, reject) => {
    let body = '';
    req.on('data', (chunk) => { body += chunk; if (body.length > 1 << 20) reject(new Error('request body too large')); });
    req.on('end', () => { try { resolve(body ? JSON.parse(body) : {}); } catch (e) { reject(e); } });
  });
}

function sse(res) {
  res.writeHead(200, {'Content-Type': 'text/event-stream', 'Cache-Control': 'no-store', Connection: 'keep-alive'});
  res.write(': driftlab\n\n');
  return (event, data, id) => {
    if (id !== undefined) res.write(`id: ${id}\n`);
    res.write(`event: ${event}\ndata: ${JSON.stringify(data)}\n\n`);
  };
}

// GET /api/jobs/:job/watch: the job's events as SSE ("job" with the Job, "metrics" with the
// Metric list); the event id is the job's sequence number, so a reconnecting EventSource
// (Last-Event-ID) resumes where it stopped. ?after=N starts after sequence N. "end" when the
// job has ended, "failure" with the error body when the stream failed.
function watch(req, res, name) {
  const after = Number(req.headers['last-event-id'] || url.parse(req.url, true).query.after || 0);
  const send = sse(res);
  let closed = false;
  const stream = jobs.WatchJob({name, after_sequence: after}, callMetadata());
  stream.on('data', (e) => {
    if (e.event === 'job') send('job', e.job, e.sequence);
    else if (e.event === 'metrics') send('metrics', e.metrics.metrics, e.sequence);
  });
  stream.on('end', () => { send('end', {}); res.end(); });
  stream.on('error', (err) => {
    if (!closed) send('failure', errorBody(err));
    res.end();
  });
  req.on('close', () => { closed = true; stream.cancel(); });
}

// GET /api/events: the newest 100 jobs ("jobs"), pushed when they change (ListJobs every second).
function events(req, res) {
  const send = sse(res);
  let last = '';
  let stopped = false;
  const tick = async () => {
    if (stopped) return;
    try {
      const r = await call(jobs, 'ListJobs', {page_size: 100});
      const text = JSON.stringify(r.jobs);
      if (text !== last) { last = text; send('jobs', r.jobs); }
    } catch (err) {
      last = '';
      send('failure', errorBody(err));
    }
    if (!stopped) setTimeout(tick, 1000);
  };
  tick();
  req.on('close', () => { stopped = true; });
}

// The fields of a StudySpec, to refuse a misspelt one (proto-loader would drop it unseen).
const STUDY_SPEC_FIELDS = new Set(def['driftlab.v1.StudySpec'].type.field.map((f) => f.name));

// The CreateStudyRequest of POST /api/studies's body: a StudySpec with display_name,
// experiment and request_id beside its fields. Throws a BadRequest-like error naming an unknown
// field as the server names its fields (study.spec.FIELD).
function createStudyRequest(body) {
  const {display_name: displayName = '', experiment = '', request_id: requestId = '', ...spec} = body;
  for (const k of Object.keys(spec)) {
    if (!STUDY_SPEC_FIELDS.has(k)) {
      const field = `study.spec.${k}`;
      const description = 'is not a field of StudySpec';
      throw {code: grpc.status.INVALID_ARGUMENT, details: `${field}: ${description}`, metadata: null,
        violations: [{field, description}]};
    }
  }
  return {study: {display_name: displayName, experiment, spec}, request_id: requestId};
}

// A resource name from a user's or a URL's "3" or "runs/3"; empty stays empty.
function resourceName(collection, id) {
  if (!id) return '';
  return id.startsWith(collection + '/') ? id : `${collection}/${id}`;
}

// A page of a List method: page_size and page_token from the query string, passed through.
const paging = (q) => ({page_size: Number(q.page_size || 0), page_token: q.page_token || ''});

const STATIC = {
  '/': ['public/index.html', 'text/html'],
  '/app.js': ['public/app.js', 'application/javascript'],
  '/style.css': ['public/style.css', 'text/css'],
  '/uPlot.iife.min.js': ['node_modules/uplot/dist/uPlot.iife.min.js', 'application/javascript'],
  '/uPlot.min.css': ['node_modules/uplot/dist/uPlot.min.css', 'text/css'],
};
// The page's views (public/views/NAME.js), by a name of word characters only.
const staticFile = (p) => {
  if (STATIC[p]) return STATIC[p];
  const m = p.match(/^\/views\/(\w+)\.js$/);
  return m ? [`public/views/${m[1]}.js`, 'application/javascript'] : null;
};

// A track's centreline and free widths as the server uses them (Track.centreline: resampled and
// smoothed), {s_m, x_m, y_m, heading_rad, width_left_m, width_right_m}; null when the server
// sends none (an uploaded track: the page draws the centreline it derives from a trace).
function trackGeometry(track) {
  const c = traceColumns(track.centreline);
  if (c.x_m && c.x_m.length) return {geometry: c, geometry_source: 'the server'};
  return {geometry: null, geometry_source: null};
}

async function route(req, res) {
  const u = url.parse(req.url, true);
  const q = u.query;
  const p = u.pathname;
  if (req.method === 'GET' && staticFile(p)) {
    const [file, type] = staticFile(p);
    fs.readFile(path.join(__dirname, file), (err, data) => {
      if (err) { res.writeHead(500); res.end(String(err)); return; }
      res.writeHead(200, {'Content-Type': type});
      res.end(data);
    });
    return;
  }
  let m;
  const get = req.method === 'GET';
  try {
    if (get && p === '/api/events') return events(req, res);
    if (get && (m = p.match(/^\/api\/jobs\/(\d+)\/watch$/))) return watch(req, res, `jobs/${m[1]}`);
    // POST /api/jobs with a Job (experiment, request_id, spec {plan|train|evaluate}): CreateJob.
    if (req.method === 'POST' && p === '/api/jobs') {
      const job = await readBody(req);
      return sendJson(res, 200, await call(jobs, 'CreateJob', {job}));
    }
    if (req.method === 'POST' && (m = p.match(/^\/api\/jobs\/(\d+)\/cancel$/))) {
      return sendJson(res, 200, await call(jobs, 'CancelJob', {name: `jobs/${m[1]}`}));
    }
    // POST /api/studies with a StudySpec and display_name (createStudyRequest): CreateStudy;
    // POST /api/studies/3/cancel and /resume: CancelStudy and ResumeStudy; /reevaluate with
    // {methods, eval_randomisation, eval_laps} (each optional): ReevaluateStudy.
    if (req.method === 'POST' && p === '/api/studies') {
      return sendJson(res, 200, await call(studies, 'CreateStudy', createStudyRequest(await readBody(req))));
    }
    if (req.method === 'POST' && (m = p.match(/^\/api\/studies\/(\d+)\/reevaluate$/))) {
      const body = await readBody(req);
      const request = {name: `studies/${m[1]}`, methods: body.methods || []};
      for (const k of ['eval_randomisation', 'eval_laps']) if (body[k] !== undefined && body[k] !== null) request[k] = body[k];
      return sendJson(res, 200, await call(studies, 'ReevaluateStudy', request));
    }
    if (req.method === 'POST' && (m = p.match(/^\/api\/studies\/(\d+)\/(cancel|resume)$/))) {
      const method = m[2] === 'cancel' ? 'CancelStudy' : 'ResumeStudy';
      return sendJson(res, 200, await call(studies, method, {name: `studies/${m[1]}`}));
    }
    if (!get) return sendJson(res, 405, {error: `${req.method} ${p} is not supported`, code: 12, field_violations: []});
    if (p === '/api/jobs') {
      return sendJson(res, 200, await call(jobs, 'ListJobs', {...paging(q), kind: q.kind || 0, state: q.state || 0,
        experiment: resourceName('experiments', q.experiment)}));
    }
    if ((m = p.match(/^\/api\/jobs\/(\d+)$/))) return sendJson(res, 200, await call(jobs, 'GetJob', {name: `jobs/${m[1]}`}));
    // The studies, newest first and without their cells (a page: page_size, page_token); one
    // study with its cells and references.
    if (p === '/api/studies') return sendJson(res, 200, await call(studies, 'ListStudies', paging(q)));
    if ((m = p.match(/^\/api\/studies\/(\d+)$/))) {
      return sendJson(res, 200, await call(studies, 'GetStudy', {name: `studies/${m[1]}`}));
    }
    if (p === '/api/experiments') {
      return sendJson(res, 200, await listAll(runs, 'ListExperiments', {page_size: 1000}, 'experiments'));
    }
    if (p === '/api/runs') {
      return sendJson(res, 200, await call(runs, 'ListRuns', {...paging(q), kind: q.kind || 0,
        experiment: resourceName('experiments', q.experiment)}));
    }
    if ((m = p.match(/^\/api\/runs\/(\d+)$/))) return sendJson(res, 200, await call(runs, 'GetRun', {name: `runs/${m[1]}`}));
    if ((m = p.match(/^\/api\/runs\/(\d+)\/metrics\/([\w.-]+)$/))) {
      return sendJson(res, 200, await call(runs, 'GetMetricHistory',
          {run: `runs/${m[1]}`, key: m[2], max_points: Number(q.max_points || 0)}));
    }
    if (p === '/api/laps') {
      const r = {...paging(q), track: q.track || '', method: q.method || '', run: resourceName('runs', q.run),
        surface: resourceName('surfaces', q.surface), completed_only: q.completed === '1'};
      if (q.max_time) r.max_lap_time_s = Number(q.max_time);  // Optional: only when given.
      return sendJson(res, 200, await call(laps, 'ListLaps', r));
    }
    if ((m = p.match(/^\/api\/laps\/(\d+)$/))) {
      const lap = await call(laps, 'GetLap', {name: `laps/${m[1]}`});
      lap.trace = traceColumns(lap.trace);
      return sendJson(res, 200, lap);
    }
    if (p === '/api/plans') {
      return sendJson(res, 200, await call(plans, 'ListPlans', {...paging(q), track: q.track || '',
        surface: resourceName('surfaces', q.surface)}));
    }
    if ((m = p.match(/^\/api\/plans\/(\d+)$/))) {
      const plan = await call(plans, 'GetPlan', {name: `plans/${m[1]}`});
      plan.nodes = traceColumns(plan.nodes);
      return sendJson(res, 200, plan);
    }
    // GET /api/tracks/NAME (NAME as a plan or lap names its track, URL-encoded): GetTrack with
    // its geometry (trackGeometry).
    if ((m = p.match(/^\/api\/tracks\/(.+)$/))) {
      const bare = decodeURIComponent(m[1]).replace(/^tracks\//, '');
      let track = {name: `tracks/${bare}`, length_m: null, closed: null};
      try {
        track = await call(tracks, 'GetTrack', {name: `tracks/${bare}`});
      } catch (err) {
        if (err.code !== grpc.status.NOT_FOUND && err.code !== grpc.status.INVALID_ARGUMENT) throw err;
        // An uploaded track ("upload:NAME@HASH") is no built-in: its name alone, without geometry.
        return sendJson(res, 200, {...track, geometry: null, geometry_source: null});
      }
      return sendJson(res, 200, {...track, ...trackGeometry(track)});
    }
    if (p === '/api/tracks') return sendJson(res, 200, await listAll(tracks, 'ListTracks', {page_size: 1000}, 'tracks'));
    // The surfaces, tarmac (the default) first; one by name ("gravel" or "surfaces/gravel").
    if (p === '/api/surfaces') return sendJson(res, 200, (await call(surfaces, 'ListSurfaces', {})).surfaces);
    if ((m = p.match(/^\/api\/surfaces\/([\w.-]+)$/))) {
      return sendJson(res, 200, await call(surfaces, 'GetSurface', {name: `surfaces/${m[1]}`}));
    }
    if (p === '/api/info') return sendJson(res, 200, await call(info, 'GetServerInfo', {}));
    sendJson(res, 404, {error: `no such page: ${p}`, code: 5, field_violations: []});
  } catch (err) {
    if (err instanceof SyntaxError) {
      return sendJson(res, 400, {error: 'request body is not JSON: ' + err.message, code: 3, field_violations: []});
    }
    fail(res, err);
  }
}

const [host, port] = [LISTEN.slice(0, LISTEN.lastIndexOf(':')), Number(LISTEN.slice(LISTEN.lastIndexOf(':') + 1))];
const server = http.createServer((req, res) => { route(req, res).catch((err) => fail(res, err)); });
if (CONN.token && !isLoopback(LISTEN)) {
  console.error(`dashboard: warning: the page on ${LISTEN} acts with the token of ${CONN.tokenSource} ` +
      'for everyone who reaches it');
}
server.listen(port, host, () => {
  console.log(`dashboard: http://${host}:${server.address().port}/ (driftlab server ${GRPC_TARGET}` +
      `${CONN.tls ? ', TLS' : ''}${CONN.token ? ', token from ' + CONN.tokenSource : ''})`);
});
for (const sig of ['SIGINT', 'SIGTERM']) process.on(sig, () => { server.close(); process.exit(0); });
