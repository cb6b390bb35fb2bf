"""Client: jobs, queries and simulator sessions of a driftlab server, with numpy results."""
import os
import time

import grpc
import numpy as np

from driftlab._stubs import pb, rpc
from driftlab.errors import JobFailed, Unavailable, from_rpc_error, job_state_name  # noqa: F401

DEFAULT_SERVER = "127.0.0.1:50051"


def _trace_dict(trace):
    """A Trace message as {column: numpy array}."""
    values = np.asarray(trace.values, dtype=np.float64).reshape(len(trace.columns), trace.rows) \
        if trace.columns else np.zeros((0, 0))
    return {name: values[i] for i, name in enumerate(trace.columns)}


def _track(track):
    """A TrackSource from a built-in name, or from CSV text given as ('name', text)."""
    src = pb.TrackSource()
    if isinstance(track, tuple):
        src.csv_name, src.csv = track
    else:
        src.name = track
    return src


class Plan:
    """A stored plan: its fields and `nodes`, {column: numpy array} (s_m, x_m, ..., time_s)."""

    def __init__(self, msg):
        self.message = msg
        self.id = msg.id
        self.run_id = msg.run_id
        self.track = msg.track
        self.lap_time_s = msg.lap_time_s
        self.converged = msg.converged
        self.closed = msg.closed
        self.summary_json = msg.summary_json
        self.nodes = _trace_dict(msg.nodes)


class Lap:
    """A stored lap: the paper's columns and, from get_lap, `trace`, {column: numpy array}."""

    def __init__(self, msg):
        self.message = msg
        for field in ("id", "run_id", "track", "method", "completed", "end_reason", "lap_time_s",
                      "sideslip_max_deg", "speed_max_mps", "speed_avg_mps", "yaw_error_max_deg",
                      "offset_max_m", "offset_avg_m", "created_unix_s"):
            setattr(self, field, getattr(msg, field))
        self.trace = _trace_dict(msg.trace) if msg.HasField("trace") else {}

    def __repr__(self):
        return (f"Lap(id={self.id}, track={self.track!r}, method={self.method!r}, "
                f"completed={self.completed}, lap_time_s={self.lap_time_s:.3f})")


class Client:
    """A connection to a driftlab server.

    target: "host:port"; default $DRIFTLAB_SERVER, else 127.0.0.1:50051. Every call raises a
    driftlab.DriftlabError subclass (InvalidArgument, NotFound, ...) when the server refuses it.
    """

    def __init__(self, target=None, timeout_s=30.0):
        self.target = target or os.environ.get("DRIFTLAB_SERVER") or DEFAULT_SERVER
        self.timeout_s = timeout_s
        options = [("grpc.max_receive_message_length", 64 << 20),
                   ("grpc.max_send_message_length", 64 << 20)]
        self.channel = grpc.insecure_channel(self.target, options=options)
        self.jobs = rpc.JobsStub(self.channel)
        self.sim = rpc.SimStub(self.channel)
        self.query = rpc.QueryStub(self.channel)

    def close(self):
        self.channel.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def call(self, method, request, timeout_s=None):
        """Calls a unary RPC, translating failures into driftlab errors."""
        try:
            return method(request, timeout=timeout_s or self.timeout_s)
        except grpc.RpcError as err:
            raise from_rpc_error(err) from None

    # ----- jobs ---------------------------------------------------------------------------------

    def submit_plan(self, track, ds_m=0.0, mu=0.0, max_speed_mps=0.0, boundary_margin_m=0.0,
                    max_outer_iterations=0, threads=0, request_id="", experiment=""):
        """Queues a minimum-lap-time plan of `track` (a name, or ('name', csv_text)). Returns the Job."""
        req = pb.PlanRequest(track=_track(track), ds_m=ds_m, mu=mu, max_speed_mps=max_speed_mps,
                             boundary_margin_m=boundary_margin_m,
                             max_outer_iterations=max_outer_iterations, threads=threads,
                             request_id=request_id, experiment=experiment)
        return self.call(self.jobs.SubmitPlan, req)

    def submit_train(self, preset, track, episodes=0, stages=None, seed=0, reference_plan_id=0,
                     checkpoint_every=0, until_lap=False, request_id="", experiment=""):
        """Queues SAC training with a preset (mlt-tgrl, mlt-rl, cl-tgrl, cl-rl, cai2020).
        stages=(M, P) sets the curriculum boundaries (paper: 100, 200); until_lap stops at the
        first deterministic evaluation lap without collision."""
        req = pb.TrainRequest(preset=preset, track=_track(track), episodes=episodes, seed=seed,
                              reference_plan_id=reference_plan_id,
                              checkpoint_every=checkpoint_every, until_lap=until_lap,
                              request_id=request_id,
                              experiment=experiment)
        if stages is not None:
            req.stage2_episode, req.stage3_episode = stages
        return self.call(self.jobs.SubmitTrain, req)

    def submit_evaluate(self, track, policy_run_id=0, classical=False, laps=0, seed=0,
                        reference_plan_id=0, centreline=False, request_id="", experiment=""):
        """Queues an evaluation of a train run's policy (policy_run_id) or the classical controller."""
        req = pb.EvaluateRequest(track=_track(track), laps=laps, seed=seed,
                                 reference_plan_id=reference_plan_id, centreline=centreline,
                                 request_id=request_id, experiment=experiment)
        if classical:
            req.classical = True
        else:
            req.policy_run_id = policy_run_id
        return self.call(self.jobs.SubmitEvaluate, req)

    def get_job(self, job_id):
        return self.call(self.jobs.GetJob, pb.GetJobRequest(job_id=job_id))

    def cancel(self, job_id):
        return self.call(self.jobs.CancelJob, pb.CancelJobRequest(job_id=job_id))

    def list_jobs(self, kind=None, state=None, experiment="", page_size=0):
        """Every matching job, newest first (pages fetched as needed). kind: 'plan', 'train',
        'evaluate'; state: 'queued', 'running', ..."""
        req = pb.ListJobsRequest(experiment=experiment, page_size=page_size)
        if kind:
            req.kind = pb.JobKind.Value("JOB_KIND_" + kind.upper())
        if state:
            req.state = pb.JobState.Value("JOB_STATE_" + state.upper())
        while True:
            resp = self.call(self.jobs.ListJobs, req)
            yield from resp.jobs
            if not resp.next_page_token:
                return
            req.page_token = resp.next_page_token

    def watch(self, job_id, after_sequence=0, reconnect_s=30.0, timeout_s=None):
        """Yields the job's events (JobEvent: .sequence, and .job or .metrics) until it has ended.

        Resumable: pass the last sequence seen as after_sequence. A dropped stream is reopened
        from the last event received, for up to reconnect_s seconds of failed attempts.
        timeout_s bounds the whole watch (TimeoutError).
        """
        last = after_sequence
        deadline = None
        end = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            try:
                remaining = None if end is None else max(0.001, end - time.monotonic())
                for event in self.jobs.WatchJob(pb.WatchJobRequest(job_id=job_id,
                                                                   after_sequence=last),
                                                timeout=remaining):
                    last = event.sequence
                    deadline = None
                    yield event
                return
            except grpc.RpcError as err:
                if err.code() == grpc.StatusCode.DEADLINE_EXCEEDED and end is not None:
                    raise TimeoutError(f"watching job {job_id}: no end after {timeout_s} s") from None
                if err.code() != grpc.StatusCode.UNAVAILABLE:
                    raise from_rpc_error(err) from None
                deadline = deadline or time.monotonic() + reconnect_s
                if time.monotonic() > deadline:
                    raise Unavailable(err.code(), err.details() or "") from None
                time.sleep(0.2)

    def wait(self, job_id, timeout_s=None, on_event=None):
        """Watches the job to its end and returns the final Job. Raises JobFailed unless it
        SUCCEEDED, TimeoutError after timeout_s."""
        for event in self.watch(job_id, timeout_s=timeout_s):
            if on_event:
                on_event(event)
        job = self.get_job(job_id)
        if job.state != pb.JOB_STATE_SUCCEEDED:
            raise JobFailed(job)
        return job

    # ----- queries ------------------------------------------------------------------------------

    def metric_history(self, run_id, key, max_points=0):
        """(steps int64 array, values float64 array) of a run's metric, downsampled on the server
        to at most max_points bucket means (0: every point)."""
        r = self.call(self.query.GetMetricHistory,
                      pb.GetMetricHistoryRequest(run_id=run_id, key=key, max_points=max_points))
        return np.asarray(r.steps, dtype=np.int64), np.asarray(r.values, dtype=np.float64)

    def get_plan(self, plan_id):
        return Plan(self.call(self.query.GetPlan, pb.GetPlanRequest(plan_id=plan_id)))

    def get_lap(self, lap_id):
        return Lap(self.call(self.query.GetLap, pb.GetLapRequest(lap_id=lap_id)))

    def list_laps(self, track="", method="", run_id=0, max_lap_time_s=0.0, completed_only=False):
        """Laps (without traces): fastest completed first, then the rest, newest first."""
        req = pb.ListLapsRequest(track=track, method=method, run_id=run_id,
                                 max_lap_time_s=max_lap_time_s, completed_only=completed_only)
        laps = []
        while True:
            resp = self.call(self.query.ListLaps, req)
            laps.extend(Lap(m) for m in resp.laps)
            if not resp.next_page_token:
                return laps
            req.page_token = resp.next_page_token

    def get_run(self, run_id):
        return self.call(self.query.GetRun, pb.GetRunRequest(run_id=run_id))

    def list_runs(self, experiment="", kind=None):
        req = pb.ListRunsRequest(experiment=experiment)
        if kind:
            req.kind = pb.JobKind.Value("JOB_KIND_" + kind.upper())
        runs = []
        while True:
            resp = self.call(self.query.ListRuns, req)
            runs.extend(resp.runs)
            if not resp.next_page_token:
                return runs
            req.page_token = resp.next_page_token

    def list_experiments(self):
        return list(self.call(self.query.ListExperiments, pb.ListExperimentsRequest()).experiments)

    def tracks(self):
        """Built-in track names with length and closure."""
        return list(self.call(self.query.ListTracks, pb.ListTracksRequest()).tracks)

    def server_info(self):
        return self.call(self.query.GetServerInfo, pb.GetServerInfoRequest())
