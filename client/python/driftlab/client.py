"""Client: jobs, runs, plans, laps, tracks, surfaces and sessions of a driftlab server, with numpy
results.

Resources are named as the API names them ("jobs/3", "plans/2", "tracks/senato",
"surfaces/gravel"); every method also takes the bare name (3, "3", "senato", "gravel") or a
result object (a Job where a plan is expected
means the job's plan) and adds the prefix. Settings left as None are not sent, so the server's
documented default applies; a zero is sent as a zero.

Results are plain Python objects built from the API messages (`.message` holds the message):
Timestamps become timezone-aware UTC datetimes (None when unset), enums lower-case strings
("succeeded", "goal", "mlt-tgrl"), traces {column: numpy array}, unset optional fields None.
"""
from __future__ import annotations

import datetime
import os
import time
from typing import Any, Callable, Dict, Iterator, List, Optional, Tuple, Union

import grpc
import numpy as np

from driftlab._stubs import pb, rpc
from driftlab.connection import DEFAULT_SERVER  # noqa: F401  (re-exported)
from driftlab.connection import MetadataInterceptor, PathLike, Settings
from driftlab.errors import (DriftlabError, FieldViolation, InvalidArgument, JobFailed,
                             bad_request_violations, from_rpc_error, status_code)
from driftlab.errors import job_state_name  # noqa: F401  (re-exported)
CHANNEL_OPTIONS = [("grpc.max_receive_message_length", 64 << 20),
                   ("grpc.max_send_message_length", 64 << 20)]

# A reference to a resource: its name ("jobs/3"), the bare id or name (3, "3", "senato"), or a
# result object that names it or refers to it.
Ref = Union[str, int, "View"]
# A track: a built-in one by name ("senato", "tracks/senato"), an uploaded CSV as
# (csv_name, csv_text), a path to a CSV file, or a TrackSource message.
TrackLike = Union[str, Tuple[str, str], "os.PathLike[str]", Any]

_TERMINAL_STATES = ("succeeded", "failed", "cancelled", "interrupted")


# ----- resource names, enums, tracks ------------------------------------------------------------

def resource_name(collection: str, value: Optional[Ref]) -> str:
    """The resource name in `collection` ("jobs", "plans", ...) of value: 3, "3" and "jobs/3" all
    give "jobs/3"; a name of another collection ("runs/5") is kept as given (the server then
    refuses it); None and "" give "" (none). A result object gives its own name if it is in the
    collection, else the one it refers to (Job -> its plan for "plans", its run for "runs")."""
    if value is None:
        return ""
    if isinstance(value, View):
        own = getattr(value, "name", "")
        if isinstance(own, str) and own.startswith(collection + "/"):
            return own
        ref = getattr(value, collection[:-1], None)
        if isinstance(ref, str) and ref:
            return ref
        raise TypeError(f"a {type(value).__name__} does not refer to one of {collection}")
    if isinstance(value, bool) or not isinstance(value, (int, np.integer, str)):
        raise TypeError(f"a name in {collection} must be a str or an int, "
                        f"not {type(value).__name__}")
    text = str(value)
    if not text or "/" in text:
        return text
    return f"{collection}/{text}"


def bare_name(value: str) -> str:
    """"senato" from "tracks/senato"; a name without a collection is returned as it is."""
    return value.split("/", 1)[1] if "/" in value else value


_ENUM_PREFIX: Dict[str, str] = {}


def _enum_prefix(enum_desc) -> str:
    prefix = _ENUM_PREFIX.get(enum_desc.full_name)
    if prefix is None:
        first = enum_desc.values_by_number[0].name  # FOO_UNSPECIFIED
        prefix = _ENUM_PREFIX[enum_desc.full_name] = first[:-len("UNSPECIFIED")]
    return prefix


def enum_label(enum_desc, number: int) -> str:
    """The lower-case label of an enum value: JOB_STATE_SUCCEEDED -> "succeeded",
    PRESET_MLT_TGRL -> "mlt-tgrl", END_REASON_U_TURN -> "u_turn"; UNSPECIFIED gives "" (for
    EndReason "none": the episode has not ended)."""
    value = enum_desc.values_by_number.get(number)
    if value is None:
        return str(number)
    label = value.name[len(_enum_prefix(enum_desc)):].lower()
    if label == "unspecified":
        return "none" if enum_desc.name == "EndReason" else ""
    return label.replace("_", "-") if enum_desc.name == "Preset" else label


def enum_number(enum_desc, value, field: str) -> int:
    """The number of an enum value given as a label ("mlt-tgrl", "succeeded"), a full name
    ("PRESET_MLT_TGRL") or a number; None and "" give 0 (UNSPECIFIED). Raises InvalidArgument
    naming `field` for an unknown label."""
    if value is None or value == "":
        return 0
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return int(value)
    prefix = _enum_prefix(enum_desc)
    key = str(value).strip().upper().replace("-", "_")
    v = enum_desc.values_by_name.get(key) or enum_desc.values_by_name.get(prefix + key)
    if v is None or v.number == 0:
        labels = ", ".join(enum_label(enum_desc, n) for n in sorted(enum_desc.values_by_number)
                           if n != 0)
        description = f"unknown {enum_desc.name} '{value}'; one of {labels}"
        raise InvalidArgument(grpc.StatusCode.INVALID_ARGUMENT, f"{field}: {description}",
                              [(field, description)])
    return v.number


def track_source(track: TrackLike, csv_name: Optional[str] = None):
    """A TrackSource: a built-in track by name ("senato" -> track "tracks/senato"), a CSV as
    (csv_name, csv_text) or a path to a CSV file (csv_name: the file's stem)."""
    if isinstance(track, pb.TrackSource):
        return track
    src = pb.TrackSource()
    if isinstance(track, tuple):
        src.csv_name, src.csv = track
    elif isinstance(track, os.PathLike):
        with open(track) as f:
            src.csv = f.read()
        src.csv_name = os.path.splitext(os.path.basename(os.fspath(track)))[0]
    else:
        src.track = resource_name("tracks", track)
    if csv_name is not None:
        src.csv_name = csv_name
    return src


_RESOURCE_FIELDS = ("cpus", "memory_mib", "time_limit_s")
# What a job may use where it runs: {"cpus": 4, "memory_mib": 8192, "time_limit_s": 7200} (any
# subset; time_limit_s may be a datetime.timedelta), or a Resources message.
ResourcesLike = Union[Dict[str, Any], Any]


def job_resources(resources: Optional[ResourcesLike] = None, **fields) -> Optional[Any]:
    """A Resources message (JobSpec.resources) from `resources` (a dict with keys cpus,
    memory_mib, time_limit_s, or a Resources message) and the keyword arguments of the same names;
    None when nothing is set. A zero is sent as a zero (the server checks the ranges: cpus
    [1, 1024], memory_mib [64, 16777216], time_limit_s [60, 31536000]). Raises TypeError for an
    unknown key or one given both ways."""
    given = {k: v for k, v in fields.items() if v is not None}
    if isinstance(resources, pb.Resources):
        from_resources = {f.name: v for f, v in resources.ListFields()}
    else:
        from_resources = {k: v for k, v in dict(resources or {}).items() if v is not None}
    unknown = sorted(set(from_resources) - set(_RESOURCE_FIELDS))
    if unknown:
        raise TypeError(f"resources: unknown key(s) {', '.join(unknown)}; "
                        f"the keys are {', '.join(_RESOURCE_FIELDS)}")
    twice = sorted(set(from_resources) & set(given))
    if twice:
        raise TypeError(f"resources: {', '.join(twice)} given both in resources= and as a "
                        "keyword argument")
    values = {**from_resources, **given}
    if not values:
        return None
    limit = values.get("time_limit_s")
    if isinstance(limit, datetime.timedelta):
        values["time_limit_s"] = int(limit.total_seconds())
    msg = pb.Resources()
    _set_optional(msg, **values)
    return msg


def _set_optional(msg, **values) -> None:
    """Sets each field whose value is not None (an `optional` field then has presence)."""
    for field, value in values.items():
        if value is not None:
            setattr(msg, field, value)


# ----- results: messages as Python objects ------------------------------------------------------

def trace_arrays(trace) -> Dict[str, np.ndarray]:
    """A Trace message as {column: float64 array of trace.rows values}."""
    if not trace.columns:
        return {}
    values = np.asarray(trace.values, dtype=np.float64).reshape(len(trace.columns), trace.rows)
    return {name: values[i] for i, name in enumerate(trace.columns)}


def to_datetime(ts) -> datetime.datetime:
    """A google.protobuf.Timestamp as a timezone-aware UTC datetime."""
    return ts.ToDatetime(tzinfo=datetime.timezone.utc)


class RpcStatus:
    """A google.rpc.Status: `code` (grpc.StatusCode), `message`, `violations` (FieldViolation
    list from a google.rpc.BadRequest in its details)."""

    def __init__(self, msg):
        self.message_proto = msg
        self.code: grpc.StatusCode = status_code(msg.code)
        self.message: str = msg.message
        self.violations: List[FieldViolation] = bad_request_violations(msg.details)

    def __repr__(self):
        return f"RpcStatus({self.code.name}, {self.message!r})"


_VIEWS: Dict[str, type] = {}


def _is_map(field) -> bool:
    return field.message_type is not None and field.message_type.GetOptions().map_entry


def _convert(msg, field):
    value = getattr(msg, field.name)
    if _is_map(field):
        vfield = field.message_type.fields_by_name["value"]
        if vfield.message_type is not None:
            return {k: view(v) for k, v in value.items()}
        return dict(value)
    if field.label == field.LABEL_REPEATED:
        if field.message_type is not None:
            return [view(m) for m in value]
        if field.enum_type is not None:
            return [enum_label(field.enum_type, v) for v in value]
        return list(value)
    if field.has_presence and not msg.HasField(field.name):
        return None
    if field.message_type is not None:
        return view(value)
    if field.enum_type is not None:
        return enum_label(field.enum_type, value)
    return value


def view(msg):
    """A message as a Python object: Timestamp -> datetime (None for the epoch, as for an unset
    one), google.rpc.Status -> RpcStatus, Trace -> {column: array}, other messages -> View (or
    its registered subclass)."""
    name = msg.DESCRIPTOR.full_name
    if name == "google.protobuf.Timestamp":
        # The epoch itself is never a time of ours: a set but empty Timestamp reads as unset.
        return to_datetime(msg) if msg.seconds or msg.nanos else None
    if name == "google.rpc.Status":
        return RpcStatus(msg)
    if name == "driftlab.v1.Trace":
        return trace_arrays(msg)
    return _VIEWS.get(name, View)(msg)


class View:
    """An API message's fields as attributes (see the module's docstring for the conversions);
    `message` is the message itself."""

    def __init__(self, msg):
        self.message = msg
        for field in msg.DESCRIPTOR.fields:
            setattr(self, field.name, _convert(msg, field))

    def __init_subclass__(cls, message: str = "", **kwargs):
        super().__init_subclass__(**kwargs)
        if message:
            _VIEWS[message] = cls

    def __eq__(self, other):
        return type(self) is type(other) and self.message == other.message

    def __repr__(self):
        shown = []
        for field in self.message.DESCRIPTOR.fields[:8]:
            value = getattr(self, field.name)
            if isinstance(value, (str, int, float, bool, datetime.datetime)) and value != "":
                shown.append(f"{field.name}={value!r}")
        return f"{type(self).__name__}({', '.join(shown)})"


def _id(name: str) -> int:
    return int(name.rsplit("/", 1)[1])


class Job(View, message="driftlab.v1.Job"):
    """A job: name "jobs/3", experiment, kind ("plan", "train", "evaluate"), state ("queued",
    "running", "succeeded", "failed", "cancelled", "interrupted"), progress, progress_text,
    create_time/start_time/end_time (datetime or None), run ("runs/5"), spec (from submit and
    get_job; else None), one of plan_result / train_result / evaluate_result / error (RpcStatus),
    last_sequence, principal (who created it: the token's name, "anonymous" on a server
    without tokens), execution (where it runs: executor "local" or "slurm", slurm_job_id,
    slurm_state ("PENDING", "RUNNING", ... as squeue names it), slurm_reason (why it is
    pending), node, last_heartbeat_time (datetime or None), attempt; None from a server that
    does not say)."""
    name: str
    principal: str
    experiment: str
    request_id: str
    kind: str
    state: str
    progress: float
    progress_text: str
    create_time: Optional[datetime.datetime]
    start_time: Optional[datetime.datetime]
    end_time: Optional[datetime.datetime]
    run: str
    error: Optional[RpcStatus]
    last_sequence: int
    execution: Optional[View]

    @property
    def id(self) -> int:
        """The number in the job's name (3 for "jobs/3")."""
        return _id(self.name)

    @property
    def done(self) -> bool:
        """Whether the job has ended (succeeded, failed, cancelled or interrupted)."""
        return self.state in _TERMINAL_STATES

    @property
    def result(self):
        """The plan_result, train_result or evaluate_result (None when there is none yet)."""
        return self.plan_result or self.train_result or self.evaluate_result

    @property
    def plan(self) -> str:
        """A plan job's plan ("plans/3"); "" until it has one."""
        return self.plan_result.plan if self.plan_result is not None else ""

    @property
    def lap(self) -> str:
        """A plan job's plan as a lap ("laps/4"); "" until it has one."""
        return self.plan_result.lap if self.plan_result is not None else ""

    @property
    def laps(self) -> List[str]:
        """An evaluate job's laps, or a plan job's one lap, in order."""
        if self.evaluate_result is not None:
            return list(self.evaluate_result.laps)
        return [self.lap] if self.lap else []


class JobEvent(View, message="driftlab.v1.JobEvent"):
    """One WatchJob event: `sequence`, and either `job` (a Job, without spec) or `metrics` (a
    list of Metric with key, step, value, wall_time_s; empty for a job event)."""
    sequence: int
    job: Optional[Job]
    metrics: list

    def __init__(self, msg):
        super().__init__(msg)
        self.metrics = self.metrics.metrics if self.metrics is not None else []


class Run(View, message="driftlab.v1.Run"):
    """A run: name "runs/5", experiment, kind, state, spec (get_run only), seed, code_version,
    create/start/end_time, error, params {str: str}, latest_metrics {str: float}, job,
    has_checkpoint, checkpoint_episode, surface ("surfaces/gravel": the surface it planned,
    trained or drove on)."""
    name: str
    surface: str
    params: Dict[str, str]
    latest_metrics: Dict[str, float]

    @property
    def id(self) -> int:
        return _id(self.name)


class Plan(View, message="driftlab.v1.Plan"):
    """A stored plan: name "plans/3", run, track, surface ("surfaces/gravel"), lap_time_s,
    converged, closed, summary (a PlanSummary: with the surface, mu and the slip-ratio bounds
    used), create_time and, from get_plan, `nodes` {column: numpy array} (s_m, x_m, y_m,
    yaw_rad, speed_mps, sideslip_rad, yaw_rate_radps, offset_m, heading_error_rad, steer_rad,
    slip_ratio, time_s); {} from list_plans."""
    name: str
    track: str
    surface: str
    lap_time_s: float
    converged: bool
    nodes: Dict[str, np.ndarray]

    def __init__(self, msg):
        super().__init__(msg)
        if self.nodes is None:
            self.nodes = {}

    @property
    def id(self) -> int:
        return _id(self.name)


_LAP_STATISTICS = ("sideslip_max_deg", "speed_max_mps", "speed_avg_mps", "yaw_error_max_deg",
                   "offset_max_m", "offset_avg_m")


class Lap(View, message="driftlab.v1.Lap"):
    """A stored lap: name "laps/4", run, track, surface ("surfaces/gravel": the surface it was
    driven on), method, completed, end_reason ("goal",
    "collision", ..., "not_converged"), lap_time_s, statistics (a LapStatistics; its
    sideslip_max_deg, speed_max_mps, speed_avg_mps, yaw_error_max_deg, offset_max_m and
    offset_avg_m are also attributes of the lap), create_time and, from get_lap, `trace`
    {column: numpy array}; {} from list_laps."""
    name: str
    track: str
    surface: str
    method: str
    completed: bool
    end_reason: str
    lap_time_s: float
    trace: Dict[str, np.ndarray]

    def __init__(self, msg):
        super().__init__(msg)
        if self.trace is None:
            self.trace = {}
        for key in _LAP_STATISTICS:
            setattr(self, key, getattr(self.statistics, key) if self.statistics else 0.0)

    @property
    def id(self) -> int:
        return _id(self.name)

    def __repr__(self):
        return (f"Lap({self.name!r}, track={self.track!r}, surface={self.surface!r}, "
                f"method={self.method!r}, "
                f"completed={self.completed}, lap_time_s={self.lap_time_s:.3f})")


class Session(View, message="driftlab.v1.Session"):
    """A simulator session: name "sessions/ID", config, observation_spec, action_spec,
    num_envs, control_period_s, reference_lap_time_s, track_length_m, idle_timeout_s,
    create_time, expire_time, steps, surface ("surfaces/gravel": the plant's), principal (who
    created it, as Job.principal; only it or an admin may use it)."""
    name: str
    principal: str
    num_envs: int
    control_period_s: float
    surface: str


class Surface(View, message="driftlab.v1.Surface"):
    """A tyre-road surface: name "surfaces/gravel", description, source, mu (the peak friction
    coefficient D of the Magic Formula), stiffness_b, shape_c, curvature_e, peak_slip and the
    planner's slip-ratio bounds min_slip_ratio, max_slip_ratio."""
    name: str
    description: str
    mu: float

    def __repr__(self):
        return f"Surface({self.name!r}, mu={self.mu:g})"


_STUDY_TERMINAL_CELL_STATES = ("succeeded", "failed", "cancelled")


class StudyCell(View, message="driftlab.v1.StudyCell"):
    """One cell of a study: one method on one track, surface and seed. method ("mlt-tgrl",
    "plan", ...), track (as Plan.track), surface ("surfaces/gravel"), seed (0 for "plan"), state
    ("pending", "training", "evaluating", "succeeded", "failed", "cancelled"), plan
    ("plans/3": the reference plan; "" where none), train_run ("runs/5"; training methods),
    jobs (every job made for it, in order), evaluate_run, laps (its evaluation laps; the plan's
    lap for "plan"), statistics (a LapStatistics over `laps` once succeeded, else None),
    env_steps, train_time_s (training spent), train_attempts, error (RpcStatus when failed)."""
    method: str
    track: str
    surface: str
    seed: int
    state: str
    plan: str
    train_run: str
    jobs: List[str]
    evaluate_run: str
    laps: List[str]
    env_steps: int
    train_time_s: float
    train_attempts: int
    error: Optional[RpcStatus]

    @property
    def done(self) -> bool:
        """Whether the cell has ended (succeeded, failed or cancelled)."""
        return self.state in _STUDY_TERMINAL_CELL_STATES

    def __repr__(self):
        return (f"StudyCell({self.method!r}, track={self.track!r}, surface={self.surface!r}, "
                f"seed={self.seed}, state={self.state!r})")


class Study(View, message="driftlab.v1.Study"):
    """A study (methods x tracks x surfaces x seeds, docs/results.md): name "studies/3",
    display_name, experiment ("experiments/study-3": its jobs' experiment), spec (a StudySpec),
    state ("running", "succeeded": every cell ended, some may have failed; "cancelled"), cells
    (StudyCell list in run order: by track, surface, seed, then method; [] from list_studies),
    cells_done, create_time / update_time / end_time (datetime or None), principal."""
    name: str
    display_name: str
    experiment: str
    state: str
    cells: List[StudyCell]
    cells_done: int
    create_time: Optional[datetime.datetime]
    update_time: Optional[datetime.datetime]
    end_time: Optional[datetime.datetime]
    principal: str

    @property
    def id(self) -> int:
        """The number in the study's name (3 for "studies/3")."""
        return _id(self.name)

    @property
    def done(self) -> bool:
        """Whether the study is no longer running (succeeded or cancelled)."""
        return self.state not in ("running", "")

    @property
    def progress(self) -> float:
        """Cells ended over cells, [0, 1]; 0 without cells (as from list_studies)."""
        return self.cells_done / len(self.cells) if self.cells else 0.0

    def cells_where(self, method: Optional[str] = None, track: Optional[str] = None,
                    surface: Optional[Ref] = None, state: Optional[str] = None
                    ) -> List[StudyCell]:
        """The cells matching every filter given (surface as "gravel" or "surfaces/gravel")."""
        surface_name = resource_name("surfaces", surface) if surface is not None else None
        return [c for c in self.cells
                if (method is None or c.method == method) and
                (track is None or c.track == bare_name(track)) and
                (surface_name is None or c.surface == surface_name) and
                (state is None or c.state == state)]

    def __repr__(self):
        return (f"Study({self.name!r}, state={self.state!r}, "
                f"cells_done={self.cells_done}/{len(self.cells)})")


# A track of a study: a track as TrackLike (seeds: the server's default, 1), (track, seeds), a
# dict {"track": ..., "seeds": N} or a StudyTrack message.
StudyTrackLike = Union[TrackLike, Tuple[TrackLike, int], Dict[str, Any]]


def study_track(track: StudyTrackLike):
    """A StudyTrack from a track ("senato", a CSV as (csv_name, csv_text), a path, a
    TrackSource), (track, seeds), {"track": track, "seeds": seeds} or a StudyTrack. Raises
    TypeError for a dict with other keys."""
    if isinstance(track, pb.StudyTrack):
        return track
    seeds = None
    if isinstance(track, dict):
        unknown = sorted(set(track) - {"track", "seeds"})
        if unknown or "track" not in track:
            raise TypeError(f"a study track as a dict has the keys track and seeds (seeds "
                            f"optional), not {', '.join(map(str, sorted(track)))}")
        track, seeds = track["track"], track.get("seeds")
    elif (isinstance(track, tuple) and len(track) == 2 and
          isinstance(track[1], (int, np.integer)) and not isinstance(track[1], bool)):
        track, seeds = track
    msg = pb.StudyTrack(track=track_source(track))
    _set_optional(msg, seeds=None if seeds is None else int(seeds))
    return msg


# ----- the client -------------------------------------------------------------------------------

class Client:
    """A connection to a driftlab server.

    target: "host:port"; default $DRIFTLAB_SERVER, else 127.0.0.1:50051. timeout_s bounds each
    unary call. Every call raises a driftlab.DriftlabError subclass (InvalidArgument, NotFound,
    ..., Unauthenticated, PermissionDenied) when the server refuses it, with the status code,
    message and field violations.

    TLS and the bearer token (keyword-only; each None falls back to its environment variable,
    see driftlab.connection):
      ca           path of the PEM file of the CA to trust ($DRIFTLAB_CA); turns TLS on.
      tls          True: TLS with the system's CA roots ($DRIFTLAB_TLS=1).
      client_cert, client_key
                   paths of the client certificate and its key, for mutual TLS
                   ($DRIFTLAB_CLIENT_CERT, $DRIFTLAB_CLIENT_KEY); turn TLS on.
      server_name  the name the server's certificate must hold, e.g. "localhost" when
                   connecting to 127.0.0.1 ($DRIFTLAB_TLS_SERVER_NAME).
      token        the bearer token ($DRIFTLAB_TOKEN); token_file: a file whose first line is
                   the token ($DRIFTLAB_TOKEN_FILE; a warning when group or others may read it).
    The token is sent as "authorization: Bearer TOKEN" on every call, over TLS or plain TCP (a
    warning when that is to another host). An unreadable file raises OSError naming it.
    """

    def __init__(self, target: Optional[str] = None, timeout_s: float = 30.0, *,
                 ca: Optional[PathLike] = None, token: Optional[str] = None,
                 token_file: Optional[PathLike] = None, client_cert: Optional[PathLike] = None,
                 client_key: Optional[PathLike] = None, tls: Optional[bool] = None,
                 server_name: Optional[str] = None):
        self.settings = Settings(target, ca=ca, token=token, token_file=token_file,
                                 client_cert=client_cert, client_key=client_key, tls=tls,
                                 server_name=server_name)
        self.target = self.settings.target
        self.timeout_s = timeout_s
        self.tls: bool = self.settings.tls
        # Metadata every call carries (the authorization header): the interceptor adds it to the
        # channel's calls; driftlab.env's core stream, which bypasses the channel, reads it here.
        self.call_metadata: Tuple[Tuple[str, str], ...] = self.settings.metadata
        credentials = self.settings.credentials()
        options = self.settings.options(CHANNEL_OPTIONS)
        # The channel itself (driftlab.env drives grpc-core calls on it), and the channel the
        # stubs use: the same one with the token's interceptor.
        self.core_channel = (grpc.secure_channel(self.target, credentials, options=options)
                             if credentials is not None else
                             grpc.insecure_channel(self.target, options=options))
        self.channel = (grpc.intercept_channel(self.core_channel,
                                               MetadataInterceptor(self.call_metadata))
                        if self.call_metadata else self.core_channel)
        self.job_service = rpc.JobServiceStub(self.channel)
        self.run_service = rpc.RunServiceStub(self.channel)
        self.plan_service = rpc.PlanServiceStub(self.channel)
        self.lap_service = rpc.LapServiceStub(self.channel)
        self.session_service = rpc.SessionServiceStub(self.channel)
        self.track_service = rpc.TrackServiceStub(self.channel)
        self.surface_service = rpc.SurfaceServiceStub(self.channel)
        self.info_service = rpc.InfoServiceStub(self.channel)
        self.study_service = rpc.StudyServiceStub(self.channel)

    def close(self) -> None:
        self.channel.close()
        if self.channel is not self.core_channel:
            self.core_channel.close()

    def aio_channel(self) -> "grpc.aio.Channel":
        """A grpc.aio channel to the same server with the same TLS settings (create it on the
        event loop that uses it). Calls on it need metadata=client.call_metadata."""
        credentials = self.settings.credentials()
        options = self.settings.options(CHANNEL_OPTIONS)
        if credentials is not None:
            return grpc.aio.secure_channel(self.target, credentials, options=options)
        return grpc.aio.insecure_channel(self.target, options=options)

    def error(self, err: grpc.RpcError) -> DriftlabError:
        """The driftlab error for a failed call, with a hint for a refused token or a failed TLS
        handshake."""
        e = from_rpc_error(err)
        hint = self.settings.hint(e.code, e.message)
        if hint:
            e.hint = hint
            e.args = (f"{e.args[0]} ({hint})",)
        return e

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def call(self, method, request, timeout_s: Optional[float] = None):
        """Calls a unary RPC, translating a failure into a driftlab error."""
        try:
            return method(request, timeout=timeout_s or self.timeout_s)
        except grpc.RpcError as err:
            raise self.error(err) from None

    def _list(self, method, request, items: str, limit: Optional[int], wrap) -> list:
        """Every item of a List method over all pages (at most `limit`)."""
        if limit is not None and limit <= 0:
            return []
        if limit is not None and not request.page_size:
            request.page_size = min(limit, 1000)
        out = []
        while True:
            resp = self.call(method, request)
            for msg in getattr(resp, items):
                out.append(wrap(msg))
                if limit is not None and len(out) >= limit:
                    return out
            if not resp.next_page_token:
                return out
            request.page_token = resp.next_page_token

    # ----- jobs ---------------------------------------------------------------------------------

    def _create_job(self, request_id: str, experiment: Optional[str], resources=None,
                    **spec) -> Job:
        job = pb.Job(experiment=resource_name("experiments", experiment), request_id=request_id,
                     spec=pb.JobSpec(resources=resources, **spec))
        return Job(self.call(self.job_service.CreateJob, pb.CreateJobRequest(job=job)))

    def submit_plan(self, track: TrackLike, ds_m: Optional[float] = None,
                    mu: Optional[float] = None, max_speed_mps: Optional[float] = None,
                    boundary_margin_m: Optional[float] = None,
                    max_outer_iterations: Optional[int] = None, threads: Optional[int] = None,
                    request_id: str = "", experiment: Optional[str] = None,
                    surface: Optional[Ref] = None, resources: Optional[ResourcesLike] = None, *,
                    cpus: Optional[int] = None, memory_mib: Optional[int] = None,
                    time_limit_s: Optional[Union[int, datetime.timedelta]] = None) -> Job:
        """Queues a minimum-lap-time plan of `track` and returns the Job (queued). Settings left
        None take the server's defaults (surface tarmac, ds_m 1 m, mu the surface's,
        boundary_margin_m 0.05 m, ...). surface: "gravel", "surfaces/gravel" or a Surface.
        A repeated request_id returns the same job.

        resources, or cpus / memory_mib / time_limit_s: what a cluster executor (Slurm) asks for
        the job, each unset one derived from the job; the local executor ignores them (see
        job_resources; server_info().executor names the server's executor). The same three
        arguments go with submit_train and submit_evaluate."""
        spec = pb.PlanJobSpec(track=track_source(track),
                              surface=resource_name("surfaces", surface))
        _set_optional(spec, ds_m=ds_m, mu=mu, max_speed_mps=max_speed_mps,
                      boundary_margin_m=boundary_margin_m,
                      max_outer_iterations=max_outer_iterations, threads=threads)
        return self._create_job(request_id, experiment,
                                job_resources(resources, cpus=cpus, memory_mib=memory_mib,
                                              time_limit_s=time_limit_s), plan=spec)

    def submit_train(self, preset: Optional[Union[str, int]] = None,
                     track: Optional[TrackLike] = None, episodes: Optional[int] = None,
                     stages: Optional[Tuple[Optional[int], Optional[int]]] = None,
                     seed: Optional[int] = None, reference_plan: Optional[Ref] = None,
                     checkpoint_every: Optional[int] = None, until_lap: bool = False,
                     request_id: str = "", experiment: Optional[str] = None,
                     surface: Optional[Ref] = None,
                     allow_surface_mismatch: bool = False, overlap: bool = False,
                     resume_run: Optional[Ref] = None,
                     resources: Optional[ResourcesLike] = None, *, cpus: Optional[int] = None,
                     memory_mib: Optional[int] = None,
                     time_limit_s: Optional[Union[int, datetime.timedelta]] = None,
                     max_env_steps: Optional[int] = None,
                     max_train_time_s: Optional[float] = None) -> Job:
        """Queues SAC training with a preset ("mlt-tgrl", "mlt-rl", "cl-tgrl", "cl-rl",
        "cai2020", and mlt-tgrl's ablations "mlt-tgrl-no-end-reward", "mlt-tgrl-no-aas") on a
        track. stages=(M, P) sets the curriculum boundaries (default 100, 200;
        either may be None); reference_plan a stored plan of the track (default: planned, for
        mlt-* presets); until_lap stops at the first deterministic evaluation lap that reaches
        the goal. surface: the plant's (and a planned reference's) surface, default tarmac; a
        reference_plan made on another surface is refused (InvalidArgument on
        job.spec.train.surface) unless allow_surface_mismatch. overlap collects on one thread
        while another updates (same update ratio, not bit-reproducible).

        resume_run ("runs/5", 5, or the train Job): continue that ended train run from its
        latest checkpoint, in the same run. preset and track may then be left None: the run's
        own preset, track, reference plan, seed, surface, stages and overlap apply (the server
        refuses different ones); episodes is the new total (default: the run's), and so are
        max_env_steps and max_train_time_s.
        max_env_steps, max_train_time_s: a training budget, the run's total: stop after that many
        env steps (the episode in progress abandoned) or seconds of training; with either,
        episodes defaults to no limit.
        resources, cpus, memory_mib, time_limit_s: as for submit_plan."""
        spec = pb.TrainJobSpec(preset=enum_number(pb.Preset.DESCRIPTOR, preset,
                                                  "job.spec.train.preset"),
                               reference_plan=resource_name("plans", reference_plan),
                               until_lap=until_lap, surface=resource_name("surfaces", surface),
                               allow_surface_mismatch=allow_surface_mismatch, overlap=overlap,
                               resume_run=resource_name("runs", resume_run))
        if track is not None:
            spec.track.CopyFrom(track_source(track))
        m, p = stages if stages is not None else (None, None)
        _set_optional(spec, episodes=episodes, stage2_episode=m, stage3_episode=p, seed=seed,
                      checkpoint_every=checkpoint_every, max_env_steps=max_env_steps,
                      max_train_time_s=max_train_time_s)
        return self._create_job(request_id, experiment,
                                job_resources(resources, cpus=cpus, memory_mib=memory_mib,
                                              time_limit_s=time_limit_s), train=spec)

    def submit_evaluate(self, track: TrackLike, policy_run: Optional[Ref] = None,
                        classical: bool = False, laps: Optional[int] = None,
                        seed: Optional[int] = None, reference_plan: Optional[Ref] = None,
                        centreline: bool = False, request_id: str = "",
                        experiment: Optional[str] = None, surface: Optional[Ref] = None,
                        allow_surface_mismatch: bool = False,
                        resources: Optional[ResourcesLike] = None, *, cpus: Optional[int] = None,
                        memory_mib: Optional[int] = None,
                        time_limit_s: Optional[Union[int, datetime.timedelta]] = None,
                        nmpc: bool = False, randomisation: float = 0.0,
                        policy_checkpoint: Optional[str] = None) -> Job:
        """Queues laps of `track` driven by a train run's policy (policy_run: "runs/5", 5, or
        the train Job), by the classical controller (classical=True), or by the NMPC tracker of
        reference_plan (nmpc=True; without a plan the job plans the track; docs/nmpc.md).
        Exactly one controller. surface: the plant's,
        default the policy run's (tarmac for the classical controller); a reference plan, or a
        policy trained, on another surface is refused unless allow_surface_mismatch.
        randomisation: each lap's friction and mass within +-this fraction ([0, 0.5]), drawn
        from the lap's seed (seed + k); 0: the nominal plant, where a lap repeats exactly.
        policy_checkpoint: "best" (the default: the policy of the run's best evaluation during
        training, when it has one) or "latest" (its latest checkpoint).
        resources, cpus, memory_mib, time_limit_s: as for submit_plan."""
        spec = pb.EvaluateJobSpec(track=track_source(track),
                                  reference_plan=resource_name("plans", reference_plan),
                                  centreline=centreline,
                                  surface=resource_name("surfaces", surface),
                                  allow_surface_mismatch=allow_surface_mismatch,
                                  randomisation=float(randomisation))
        if sum([classical, nmpc, policy_run is not None]) != 1:
            raise ValueError("give exactly one controller: policy_run, classical=True or nmpc=True")
        if classical:
            spec.classical = True
        elif nmpc:
            spec.nmpc = True
        elif policy_run is not None:
            spec.policy_run = resource_name("runs", policy_run)
        if policy_checkpoint is not None:
            if policy_checkpoint not in ("best", "latest"):
                raise ValueError(f"policy_checkpoint is 'best' or 'latest', not {policy_checkpoint!r}")
            spec.policy_checkpoint = (pb.POLICY_CHECKPOINT_BEST if policy_checkpoint == "best"
                                      else pb.POLICY_CHECKPOINT_LATEST)
        _set_optional(spec, laps=laps, seed=seed)
        return self._create_job(request_id, experiment,
                                job_resources(resources, cpus=cpus, memory_mib=memory_mib,
                                              time_limit_s=time_limit_s), evaluate=spec)

    def get_job(self, job: Ref) -> Job:
        """The job with its spec."""
        return Job(self.call(self.job_service.GetJob,
                             pb.GetJobRequest(name=resource_name("jobs", job))))

    def cancel(self, job: Ref) -> Job:
        """Cancels a queued job at once, asks a running one to stop (a train job checkpoints)."""
        return Job(self.call(self.job_service.CancelJob,
                             pb.CancelJobRequest(name=resource_name("jobs", job))))

    def list_jobs(self, kind: Optional[str] = None, state: Optional[str] = None,
                  experiment: Optional[str] = None, limit: Optional[int] = None,
                  page_size: int = 0) -> List[Job]:
        """Matching jobs, newest first, over all pages (at most `limit`), without spec.
        kind: "plan", "train", "evaluate"; state: "queued", "running", "succeeded", ..."""
        req = pb.ListJobsRequest(
            page_size=page_size, experiment=resource_name("experiments", experiment),
            kind=enum_number(pb.JobKind.DESCRIPTOR, kind, "kind"),
            state=enum_number(pb.JobState.DESCRIPTOR, state, "state"))
        return self._list(self.job_service.ListJobs, req, "jobs", limit, Job)

    def watch(self, job: Ref, after_sequence: int = 0, reconnect_s: float = 30.0,
              timeout_s: Optional[float] = None) -> Iterator[JobEvent]:
        """Yields the job's events (JobEvent: sequence, and job or metrics) until it has ended.

        Resumable: pass the last sequence seen as after_sequence. A dropped stream is reopened
        after the last event received, for up to reconnect_s seconds of failed attempts.
        timeout_s bounds the whole watch (TimeoutError).
        """
        name = resource_name("jobs", job)
        last = after_sequence
        retry_until = None
        end = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            try:
                remaining = None if end is None else max(0.001, end - time.monotonic())
                stream = self.job_service.WatchJob(
                    pb.WatchJobRequest(name=name, after_sequence=last), timeout=remaining)
                try:
                    for event in stream:
                        last = event.sequence
                        retry_until = None
                        yield JobEvent(event)
                finally:
                    stream.cancel()  # Ended, failed, or the caller stopped iterating.
                return
            except grpc.RpcError as err:
                if err.code() == grpc.StatusCode.DEADLINE_EXCEEDED and end is not None:
                    raise TimeoutError(f"watching {name}: not ended after {timeout_s} s") from None
                if err.code() != grpc.StatusCode.UNAVAILABLE:
                    raise self.error(err) from None
                retry_until = retry_until or time.monotonic() + reconnect_s
                if time.monotonic() > retry_until:
                    raise self.error(err) from None
                time.sleep(0.2)

    def wait(self, job: Ref, timeout_s: Optional[float] = None,
             on_event: Optional[Callable[[JobEvent], None]] = None) -> Job:
        """Watches the job to its end and returns the final Job (with spec). Raises JobFailed
        unless it succeeded, TimeoutError after timeout_s."""
        for event in self.watch(job, timeout_s=timeout_s):
            if on_event:
                on_event(event)
        final = self.get_job(job)
        if final.state != "succeeded":
            raise JobFailed(final)
        return final

    # ----- runs and experiments -----------------------------------------------------------------

    def get_run(self, run: Ref) -> Run:
        """A run with its spec, params and latest metrics (a Job gives its run)."""
        return Run(self.call(self.run_service.GetRun,
                             pb.GetRunRequest(name=resource_name("runs", run))))

    def list_runs(self, experiment: Optional[str] = None, kind: Optional[str] = None,
                  limit: Optional[int] = None, page_size: int = 0) -> List[Run]:
        """Matching runs, newest first, over all pages (at most `limit`), without spec."""
        req = pb.ListRunsRequest(experiment=resource_name("experiments", experiment),
                                 kind=enum_number(pb.JobKind.DESCRIPTOR, kind, "kind"),
                                 page_size=page_size)
        return self._list(self.run_service.ListRuns, req, "runs", limit, Run)

    def list_experiments(self, limit: Optional[int] = None, page_size: int = 0) -> List[View]:
        """Experiments by name (name "experiments/NAME", create_time, run_count)."""
        req = pb.ListExperimentsRequest(page_size=page_size)
        return self._list(self.run_service.ListExperiments, req, "experiments", limit, view)

    def metric_history(self, run: Ref, key: str,
                       max_points: int = 0) -> Tuple[np.ndarray, np.ndarray]:
        """(steps int64 array, values float64 array) of a run's metric, downsampled on the server
        to at most max_points bucket means (0: every point). A Job gives its run."""
        r = self.call(self.run_service.GetMetricHistory,
                      pb.GetMetricHistoryRequest(run=resource_name("runs", run), key=key,
                                                 max_points=max_points))
        return np.asarray(r.steps, dtype=np.int64), np.asarray(r.values, dtype=np.float64)

    # ----- plans and laps -----------------------------------------------------------------------

    def get_plan(self, plan: Ref) -> Plan:
        """A plan with its nodes as numpy arrays (a plan Job gives its plan)."""
        return Plan(self.call(self.plan_service.GetPlan,
                              pb.GetPlanRequest(name=resource_name("plans", plan))))

    def list_plans(self, track: Optional[str] = None, limit: Optional[int] = None,
                   page_size: int = 0, surface: Optional[Ref] = None) -> List[Plan]:
        """Plans, newest first, without nodes; track filters by Plan.track ("senato"), surface
        by Plan.surface ("gravel" or "surfaces/gravel")."""
        req = pb.ListPlansRequest(track=bare_name(track or ""),
                                  surface=resource_name("surfaces", surface), page_size=page_size)
        return self._list(self.plan_service.ListPlans, req, "plans", limit, Plan)

    def get_lap(self, lap: Ref) -> Lap:
        """A lap with its trace as numpy arrays (a plan Job gives its lap)."""
        return Lap(self.call(self.lap_service.GetLap,
                             pb.GetLapRequest(name=resource_name("laps", lap))))

    def list_laps(self, track: Optional[str] = None, method: Optional[str] = None,
                  run: Optional[Ref] = None, max_lap_time_s: Optional[float] = None,
                  completed_only: bool = False, limit: Optional[int] = None,
                  page_size: int = 0, surface: Optional[Ref] = None) -> List[Lap]:
        """Laps without traces: fastest completed first, then the rest, newest first.
        max_lap_time_s keeps only completed laps at most that long; surface ("gravel") only
        laps driven on it."""
        req = pb.ListLapsRequest(track=bare_name(track or ""), method=method or "",
                                 run=resource_name("runs", run), completed_only=completed_only,
                                 surface=resource_name("surfaces", surface),
                                 page_size=page_size)
        _set_optional(req, max_lap_time_s=max_lap_time_s)
        return self._list(self.lap_service.ListLaps, req, "laps", limit, Lap)

    def save_lap(self, trace, track: Optional[str] = None, method: str = "python",
                 end_reason: Optional[Union[str, int]] = None,
                 lap_time_s: Optional[float] = None, run: Optional[Ref] = None,
                 surface: Optional[Ref] = None) -> Lap:
        """Stores a lap driven here (LapService.CreateLap) and returns it, without its trace;
        it lists with list_laps like the server's own. trace: a LapRecord (env.record_lap,
        env.LapRecorder), whose track, surface, end_reason and lap_time_s are the defaults, or
        {column: values} with at least x_m, y_m, speed_mps, sideslip_rad, time_s (the columns
        Trace names for a lap). track: a built-in track ("senato"). method: how it was driven,
        1 to 64 printable bytes ("python:my-policy"). end_reason: "goal", "collision", ...
        (None: the lap had not ended); lap_time_s: the time at the line on "goal". The server
        computes s_m, offset_m, completed and the statistics itself (docs/server.md)."""
        columns = trace
        if hasattr(trace, "columns") and not isinstance(trace, dict):
            columns = trace.columns
            track = track if track is not None else trace.track
            surface = surface if surface is not None else trace.surface
            end_reason = end_reason if end_reason is not None else trace.end_reason
            lap_time_s = lap_time_s if lap_time_s is not None else trace.lap_time_s
        if not track:
            raise ValueError("save_lap needs a track (a built-in track's name, e.g. 'senato')")
        arrays = {str(k): np.asarray(v, dtype=np.float64).ravel() for k, v in columns.items()}
        rows = {len(v) for v in arrays.values()}
        if len(rows) > 1:
            raise ValueError("save_lap: the trace's columns differ in length: " +
                             ", ".join(f"{k} {len(v)}" for k, v in arrays.items()))
        msg = pb.Trace(columns=list(arrays), rows=rows.pop() if rows else 0)
        msg.values.extend(np.concatenate(list(arrays.values())).tolist() if arrays else [])
        lap = pb.Lap(track=bare_name(track), method=method, trace=msg,
                     run=resource_name("runs", run), surface=resource_name("surfaces", surface),
                     lap_time_s=float(lap_time_s or 0.0),
                     end_reason=enum_number(pb.EndReason.DESCRIPTOR,
                                            end_reason if end_reason not in (None, "none")
                                            else 0, "lap.end_reason"))
        return Lap(self.call(self.lap_service.CreateLap, pb.CreateLapRequest(lap=lap)))

    # ----- studies ------------------------------------------------------------------------------

    def create_study(self, methods: Union[str, List[str]], tracks: List[StudyTrackLike],
                     surfaces: Optional[List[Ref]] = None,
                     train_env_steps: Optional[int] = None,
                     train_time_s: Optional[Union[float, datetime.timedelta]] = None,
                     eval_laps: Optional[int] = None, max_parallel_jobs: Optional[int] = None,
                     checkpoint_every: Optional[int] = None, overlap: bool = False,
                     display_name: str = "", experiment: Optional[str] = None,
                     request_id: str = "",
                     eval_randomisation: Optional[float] = None) -> Study:
        """Creates a study and returns it RUNNING: every method in `methods` ("plan",
        "mlt-tgrl", "mlt-rl", "cl-tgrl", "cl-rl", "cai2020", "mlt-tgrl-no-end-reward",
        "mlt-tgrl-no-aas", "classical", "nmpc") on every track, surface and seed.

        tracks: each a track name ("senato"), (track, seeds) (seeds 1..N of every training
        method, default 1), {"track": ..., "seeds": N}, or any track submit_plan takes.
        surfaces: "gravel" or "surfaces/gravel" each (None: tarmac only). The training budget,
        one of train_env_steps (env steps per train cell) or train_time_s (seconds, or a
        timedelta), is required with a training method. eval_laps (default 10),
        eval_randomisation (each evaluation lap's friction and mass within +-this fraction,
        drawn from the lap's seed; default 0.1, 0: the nominal plant), max_parallel_jobs (default the server's workers), checkpoint_every (episodes, default
        25), overlap (TrainJobSpec.overlap). experiment: the jobs' experiment (default
        "study-N"). A repeated request_id returns the same study. The server checks the ranges
        and refuses a bad spec with InvalidArgument naming the field (study.spec.tracks[1]...)."""
        if isinstance(methods, str):
            methods = [methods]
        if train_env_steps is not None and train_time_s is not None:
            raise ValueError("give one training budget: train_env_steps or train_time_s")
        if isinstance(train_time_s, datetime.timedelta):
            train_time_s = train_time_s.total_seconds()
        spec = pb.StudySpec(methods=list(methods), tracks=[study_track(t) for t in tracks],
                            surfaces=[resource_name("surfaces", s) for s in surfaces or []],
                            overlap=overlap)
        _set_optional(spec, train_env_steps=train_env_steps,
                      train_time_s=None if train_time_s is None else float(train_time_s),
                      eval_laps=eval_laps, max_parallel_jobs=max_parallel_jobs,
                      checkpoint_every=checkpoint_every,
                      eval_randomisation=None if eval_randomisation is None
                      else float(eval_randomisation))
        study = pb.Study(display_name=display_name,
                         experiment=resource_name("experiments", experiment), spec=spec)
        return Study(self.call(self.study_service.CreateStudy,
                               pb.CreateStudyRequest(study=study, request_id=request_id)))

    def get_study(self, study: Ref) -> Study:
        """A study with its cells ("studies/3", 3 or a Study)."""
        return Study(self.call(self.study_service.GetStudy,
                               pb.GetStudyRequest(name=resource_name("studies", study))))

    def list_studies(self, limit: Optional[int] = None, page_size: int = 0) -> List[Study]:
        """Studies, newest first, over all pages (at most `limit`), without cells."""
        req = pb.ListStudiesRequest(page_size=page_size)
        return self._list(self.study_service.ListStudies, req, "studies", limit, Study)

    def cancel_study(self, study: Ref) -> Study:
        """Stops making jobs for the study and cancels its queued and running ones (train cells
        checkpoint); returns it CANCELLED."""
        return Study(self.call(self.study_service.CancelStudy,
                               pb.CancelStudyRequest(name=resource_name("studies", study))))

    def resume_study(self, study: Ref) -> Study:
        """Continues a cancelled study: cells that did not succeed run again (a train cell from
        its run's latest checkpoint). A running study is returned as it is."""
        return Study(self.call(self.study_service.ResumeStudy,
                               pb.ResumeStudyRequest(name=resource_name("studies", study))))

    def reevaluate_study(self, study: Ref, methods: Optional[Union[str, List[str]]] = None,
                         eval_randomisation: Optional[float] = None,
                         eval_laps: Optional[int] = None) -> Study:
        """Evaluates an ended study's succeeded cells again, keeping their training: those of
        `methods` (default every method but "plan"), or, with new settings (eval_randomisation,
        eval_laps, stored in the study's spec), every cell. Returns the study RUNNING again;
        wait_study follows it. A running study is refused (FailedPrecondition)."""
        if isinstance(methods, str):
            methods = [methods]
        req = pb.ReevaluateStudyRequest(name=resource_name("studies", study),
                                        methods=list(methods or []))
        _set_optional(req, eval_randomisation=None if eval_randomisation is None
                      else float(eval_randomisation), eval_laps=eval_laps)
        return Study(self.call(self.study_service.ReevaluateStudy, req))

    def wait_study(self, study: Ref, timeout_s: Optional[float] = None, poll_s: float = 5.0,
                   on_progress: Optional[Callable[[Study], None]] = None,
                   reconnect_s: float = 60.0) -> Study:
        """Polls the study every poll_s seconds until it is no longer running and returns it
        (state "succeeded" or "cancelled"; a succeeded study may hold failed cells: see each
        cell's state and error). on_progress(study) is called with the first answer and with
        every one that differs from the one before. A server that is unavailable (restarting)
        is asked again for up to reconnect_s seconds in a row. Raises TimeoutError after
        timeout_s."""
        name = resource_name("studies", study)
        end = None if timeout_s is None else time.monotonic() + timeout_s
        last = None
        retry_until = None
        while True:
            try:
                current = self.get_study(name)
                retry_until = None
            except DriftlabError as err:
                if err.code != grpc.StatusCode.UNAVAILABLE:
                    raise
                retry_until = retry_until or time.monotonic() + reconnect_s
                if time.monotonic() > retry_until:
                    raise
                current = None
            if current is not None:
                if on_progress is not None and (last is None or
                                                current.message != last.message):
                    on_progress(current)
                last = current
                if current.done:
                    return current
            now = time.monotonic()
            if end is not None and now >= end:
                done = f"{last.cells_done}/{len(last.cells)} cells done" if last else "no answer"
                raise TimeoutError(f"waiting for {name}: still running after {timeout_s} s "
                                   f"({done})")
            time.sleep(poll_s if end is None else min(poll_s, end - now))

    # ----- tracks, sessions, the server ---------------------------------------------------------

    def get_track(self, track: Ref) -> View:
        """A built-in track: name "tracks/NAME", length_m, closed."""
        return view(self.call(self.track_service.GetTrack,
                              pb.GetTrackRequest(name=resource_name("tracks", track))))

    def list_tracks(self, limit: Optional[int] = None, page_size: int = 0) -> List[View]:
        """The built-in tracks by name (name "tracks/NAME", length_m, closed)."""
        req = pb.ListTracksRequest(page_size=page_size)
        return self._list(self.track_service.ListTracks, req, "tracks", limit, view)

    tracks = list_tracks

    def get_surface(self, surface: Ref) -> Surface:
        """A tyre-road surface by name ("gravel" or "surfaces/gravel")."""
        return Surface(self.call(self.surface_service.GetSurface,
                                 pb.GetSurfaceRequest(name=resource_name("surfaces", surface))))

    def list_surfaces(self) -> List[Surface]:
        """The surfaces the server knows, tarmac (the default) first."""
        resp = self.call(self.surface_service.ListSurfaces, pb.ListSurfacesRequest())
        return [Surface(s) for s in resp.surfaces]

    def get_session(self, session: Ref) -> Session:
        return Session(self.call(self.session_service.GetSession,
                                 pb.GetSessionRequest(name=resource_name("sessions", session))))

    def list_sessions(self, limit: Optional[int] = None, page_size: int = 0) -> List[Session]:
        """Open sessions, oldest first."""
        req = pb.ListSessionsRequest(page_size=page_size)
        return self._list(self.session_service.ListSessions, req, "sessions", limit, Session)

    def delete_session(self, session: Ref) -> None:
        self.call(self.session_service.DeleteSession,
                  pb.DeleteSessionRequest(name=resource_name("sessions", session)))

    def server_info(self) -> View:
        """version, build, start_time, database (admins only; "" otherwise), workers,
        queue_limit, open_sessions, max_sessions, tls, tokens, principal and scope (the caller,
        as the server sees it), max_queued_jobs_per_principal, max_sessions_per_principal,
        executor (where jobs run: "local" or "slurm")."""
        return view(self.call(self.info_service.GetServerInfo, pb.GetServerInfoRequest()))
