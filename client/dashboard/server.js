#!/usr/bin/env node
// The driftlab dashboard: a thin bridge from the gRPC API (proto/driftlab/v1) to HTTP. JSON for
// queries, Server-Sent Events for live updates, and the static page in public/. It holds no
// planning, simulation or training logic.
//
//   node server.js [--grpc 127.0.0.1:50051] [--listen 127.0.0.1:8080]
//
// Prints "dashboard: http://HOST:PORT/" when it listens (port 0 picks a free one).
'use strict';

const http = require('http');
const fs = require('fs');
const path = require('path');
const url = require('url');
const grpc = require('@grpc/grpc-js');
const protoLoader = require('@grpc/proto-loader');

function arg(name, def) {
  const i = process.argv.indexOf('--' + name);
  return i > 0 && i + 1 < process.argv.length ? process.argv[i + 1] : def;
}
const GRPC_TARGET = arg('grpc', process.env.DRIFTLAB_SERVER || '127.0.0.1:50051');
const LISTEN = arg('listen', '127.0.0.1:8080');
const PROTO = arg('proto', path.join(__dirname, '..', '..', 'proto', 'driftlab', 'v1', 'driftlab.proto'));

const def = protoLoader.loadSync(PROTO, {keepCase: true, longs: Number, enums: String, defaults: true, oneofs: true});
const v1 = grpc.loadPackageDefinition(def).driftlab.v1;
const opts = {'grpc.max_receive_message_length': 64 << 20};
const jobs = new v1.Jobs(GRPC_TARGET, grpc.credentials.createInsecure(), opts);
const query = new v1.Query(GRPC_TARGET, grpc.credentials.createInsecure(), opts);

const HTTP_STATUS = {3: 400, 5: 404, 9: 409, 8: 429, 14: 503, 4: 504};

function call(client, method, req) {
  return new Promise((resolve, reject) => {
    client[method](req, {deadline: Date.now() + 30000}, (err, resp) => (err ? reject(err) : resolve(resp)));
  });
}

function sendJson(res, status, body) {
  const data = JSON.stringify(body);
  res.writeHead(status, {'Content-Type': 'application/json', 'Cache-Control': 'no-store'});
  res.end(data);
}

function fail(res, err) {
  sendJson(res, HTTP_STATUS[err.code] || 502, {error: err.details || String(err), code: err.code});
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

// GET /api/watch/:job — the job's events as SSE; the event id is the job's sequence number, so
// a reconnecting EventSource (Last-Event-ID) resumes where it stopped.
function watch(req, res, jobId) {
  const after = Number(req.headers['last-event-id'] || url.parse(req.url, true).query.after || 0);
  const send = sse(res);
  const stream = jobs.WatchJob({job_id: jobId, after_sequence: after});
  stream.on('data', (e) => {
    if (e.job) send('job', e.job, e.sequence);
    else send('metrics', e.metrics.metrics, e.sequence);
  });
  stream.on('end', () => { send('end', {}); res.end(); });
  stream.on('error', (err) => {
    if (err.code !== grpc.status.CANCELLED) send('failure', {error: err.details, code: err.code});
    res.end();
  });
  req.on('close', () => stream.cancel());
}

// GET /api/events — the job list, pushed when it changes (polled from ListJobs every second).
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
      send('failure', {error: err.details || String(err), code: err.code});
    }
    if (!stopped) setTimeout(tick, 1000);
  };
  tick();
  req.on('close', () => { stopped = true; });
}

const STATIC = {
  '/': ['public/index.html', 'text/html'],
  '/app.js': ['public/app.js', 'application/javascript'],
  '/style.css': ['public/style.css', 'text/css'],
  '/uPlot.iife.min.js': ['node_modules/uplot/dist/uPlot.iife.min.js', 'application/javascript'],
  '/uPlot.min.css': ['node_modules/uplot/dist/uPlot.min.css', 'text/css'],
};

async function route(req, res) {
  const u = url.parse(req.url, true);
  const q = u.query;
  const p = u.pathname;
  if (req.method === 'GET' && STATIC[p]) {
    const [file, type] = STATIC[p];
    fs.readFile(path.join(__dirname, file), (err, data) => {
      if (err) { res.writeHead(500); res.end(String(err)); return; }
      res.writeHead(200, {'Content-Type': type});
      res.end(data);
    });
    return;
  }
  let m;
  try {
    if (p === '/api/events') return events(req, res);
    if ((m = p.match(/^\/api\/watch\/([\w-]+)$/))) return watch(req, res, m[1]);
    if (req.method === 'POST' && (m = p.match(/^\/api\/jobs\/(plan|train|evaluate)$/))) {
      const body = await readBody(req);
      const method = {plan: 'SubmitPlan', train: 'SubmitTrain', evaluate: 'SubmitEvaluate'}[m[1]];
      return sendJson(res, 200, await call(jobs, method, body));
    }
    if (req.method === 'POST' && (m = p.match(/^\/api\/jobs\/([\w-]+)\/cancel$/))) {
      return sendJson(res, 200, await call(jobs, 'CancelJob', {job_id: m[1]}));
    }
    if (p === '/api/jobs') return sendJson(res, 200, (await call(jobs, 'ListJobs', {page_size: 100})).jobs);
    if ((m = p.match(/^\/api\/jobs\/([\w-]+)$/))) return sendJson(res, 200, await call(jobs, 'GetJob', {job_id: m[1]}));
    if (p === '/api/runs') return sendJson(res, 200, (await call(query, 'ListRuns', {experiment: q.experiment || '', page_size: 200})).runs);
    if ((m = p.match(/^\/api\/runs\/(\d+)$/))) return sendJson(res, 200, await call(query, 'GetRun', {run_id: Number(m[1])}));
    if ((m = p.match(/^\/api\/runs\/(\d+)\/metrics\/([\w.-]+)$/))) {
      const r = await call(query, 'GetMetricHistory', {run_id: Number(m[1]), key: m[2], max_points: Number(q.max_points || 0)});
      return sendJson(res, 200, r);
    }
    if (p === '/api/laps') {
      const r = await call(query, 'ListLaps', {track: q.track || '', method: q.method || '', run_id: Number(q.run || 0),
        max_lap_time_s: Number(q.max_time || 0), completed_only: q.completed === '1', page_size: 500});
      return sendJson(res, 200, r.laps);
    }
    if ((m = p.match(/^\/api\/laps\/(\d+)$/))) {
      const lap = await call(query, 'GetLap', {lap_id: Number(m[1])});
      lap.trace = traceColumns(lap.trace);
      return sendJson(res, 200, lap);
    }
    if ((m = p.match(/^\/api\/plans\/(\d+)$/))) {
      const plan = await call(query, 'GetPlan', {plan_id: Number(m[1])});
      plan.nodes = traceColumns(plan.nodes);
      return sendJson(res, 200, plan);
    }
    if (p === '/api/tracks') return sendJson(res, 200, (await call(query, 'ListTracks', {})).tracks);
    if (p === '/api/info') return sendJson(res, 200, await call(query, 'GetServerInfo', {}));
    sendJson(res, 404, {error: `no such page: ${p}`});
  } catch (err) {
    if (err instanceof SyntaxError) return sendJson(res, 400, {error: 'request body is not JSON: ' + err.message});
    fail(res, err);
  }
}

const [host, port] = [LISTEN.slice(0, LISTEN.lastIndexOf(':')), Number(LISTEN.slice(LISTEN.lastIndexOf(':') + 1))];
const server = http.createServer((req, res) => { route(req, res).catch((err) => fail(res, err)); });
server.listen(port, host, () => {
  console.log(`dashboard: http://${host}:${server.address().port}/ (driftlab server ${GRPC_TARGET})`);
});
for (const sig of ['SIGINT', 'SIGTERM']) process.on(sig, () => { server.close(); process.exit(0); });
