"""The simulator as a Gymnasium-style environment, stepped remotely on a driftlab server.

RemoteEnv follows the Gymnasium API (reset(seed, options) -> (obs, info); step(action) ->
(obs, reward, terminated, truncated, info)) and works without gymnasium; when gymnasium is
installed it is a gymnasium.Env and its spaces are gymnasium.spaces.Box. VectorRemoteEnv steps
num_envs environments in one call (auto-reset, like Gymnasium's vector envs).

Transports (`transport=`):
  "stream" (default)  SessionService.StreamSession: one bidirectional stream for the env's life
                      (no per-call set-up), driven from the caller's thread (_CoreStream).
  "unary"             one ResetSession / StepSession call per reset / step.
Both send the same request bytes and decode the same StepSessionResponse bytes, so their results
are identical. Step requests are written straight as wire bytes and observations are read
straight from the response's wire bytes (numpy over a protobuf repeated field costs ~0.2 us per
element; this is a memory copy).
"""
from __future__ import annotations

import queue
import struct
from typing import Any, Dict, Optional, Tuple

import grpc
import numpy as np

from driftlab._stubs import pb, status_pb2
from driftlab.client import (Client, Ref, Session, TrackLike, enum_label,
                             enum_number, resource_name, track_source)
from driftlab.errors import InvalidArgument, from_rpc_error, from_status

try:  # grpcio's internal API, for _CoreStream; grpcio 1.51 has it.
    from grpc._cython import cygrpc as _cygrpc
    import grpc._channel  # noqa: F401
except ImportError:  # pragma: no cover - depends on the grpcio version
    _cygrpc = None

_CODES = {code.value[0]: code for code in grpc.StatusCode}

try:  # Optional.
    import gymnasium as _gym
except ImportError:  # pragma: no cover - depends on the machine
    _gym = None

_END_REASON = pb.EndReason.DESCRIPTOR
END_REASONS = {v.number: enum_label(_END_REASON, v.number) for v in _END_REASON.values}
_END_REASON_LABELS = np.array([END_REASONS.get(i, "none") for i in range(max(END_REASONS) + 1)])


def _end_reason_labels(numbers: np.ndarray) -> np.ndarray:
    """EndReason numbers as an array of labels ("none", "goal", ...; unknown numbers "none")."""
    if numbers.size and (numbers.min() < 0 or numbers.max() >= len(_END_REASON_LABELS)):
        return np.array([END_REASONS.get(int(e), "none") for e in numbers])
    return _END_REASON_LABELS[numbers]
_SERVICE = "/driftlab.v1.SessionService/"


class Box:
    """A box space with per-element bounds: low, high, shape, dtype, names; sample, contains."""

    def __init__(self, low, high, names=(), dtype=np.float64, seed=None):
        self.low = np.asarray(low, dtype=dtype)
        self.high = np.asarray(high, dtype=dtype)
        self.shape = self.low.shape
        self.dtype = np.dtype(dtype)
        self.names = list(names)
        self._rng = np.random.default_rng(seed)

    def seed(self, seed=None):
        self._rng = np.random.default_rng(seed)

    def sample(self):
        return self._rng.uniform(self.low, self.high).astype(self.dtype)

    def contains(self, x):
        x = np.asarray(x)
        return x.shape == self.shape and bool(np.all(x >= self.low) and np.all(x <= self.high))

    def __repr__(self):
        return f"Box({self.low.tolist()}, {self.high.tolist()}, shape={self.shape})"


def _space(spec, batch=None):
    low, high = np.asarray(spec.low), np.asarray(spec.high)
    if batch is not None:
        low, high = np.tile(low, (batch, 1)), np.tile(high, (batch, 1))
    if _gym is not None:
        space = _gym.spaces.Box(low=low, high=high, dtype=np.float64)
        space.names = list(spec.names)
        return space
    return Box(low, high, names=spec.names)


# ----- wire format ------------------------------------------------------------------------------

def _varint(buf, i: int) -> Tuple[int, int]:
    """(value, next index) of the varint at buf[i]."""
    b = buf[i]
    if b < 0x80:
        return b, i + 1
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7


def _encode_varint(value: int) -> bytes:
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _fields(buf, start: int = 0, end: Optional[int] = None) -> Dict[int, list]:
    """{field number: [(wire type, value or (offset, length))]} of the top-level fields of a
    serialized message in buf[start:end]."""
    out: Dict[int, list] = {}
    i, n = start, len(buf) if end is None else end
    while i < n:
        tag, i = _varint(buf, i)
        field, wire = tag >> 3, tag & 7
        if wire == 2:
            length, i = _varint(buf, i)
            item = (2, (i, length))
            i += length
        elif wire == 0:
            value, i = _varint(buf, i)
            item = (0, value)
        elif wire == 1:
            item = (1, (i, 8))
            i += 8
        elif wire == 5:
            item = (5, (i, 4))
            i += 4
        else:
            raise ValueError(f"unexpected wire type {wire} at byte {i}")
        out.setdefault(field, []).append(item)
    return out


def _doubles(buf, items) -> np.ndarray:
    """A repeated double field (packed or not) as a float64 array (a copy)."""
    if not items:
        return np.zeros(0)
    chunks = [np.frombuffer(buf, dtype="<f8", count=length // 8, offset=offset)
              for _, (offset, length) in items]
    return np.concatenate(chunks) if len(chunks) > 1 else chunks[0].copy()


def _varints(buf, items) -> np.ndarray:
    """A repeated varint field (bool or enum; packed or not) as an int64 array."""
    if len(items) == 1 and items[0][0] == 2:
        offset, length = items[0][1]
        if not length:
            return np.zeros(0, dtype=np.int64)
        packed = np.frombuffer(buf, dtype=np.uint8, count=length, offset=offset)
        if packed.max() < 0x80:  # Every value one byte (bools, end reasons): no decoding.
            return packed.astype(np.int64)
    out = []
    for wire, value in items:
        if wire == 0:
            out.append(value)
            continue
        offset, length = value
        i, end = offset, offset + length
        while i < end:
            v, i = _varint(buf, i)
            out.append(v)
    return np.asarray(out, dtype=np.int64)


def _packed_doubles(buf, fields) -> Dict[int, np.ndarray]:
    """{field number: float64 array} of repeated double fields of a serialized message."""
    parsed = _fields(buf)
    return {f: _doubles(buf, parsed.get(f, ())) for f in fields}


class _StepRequests:
    """Serialized step requests of one session, built from the actions' bytes: the session
    field and the actions' tag and length are written once per action size."""

    def __init__(self, session: str, wrap: bytes = b""):
        name = session.encode()
        self._session = b"\x0a" + _encode_varint(len(name)) + name
        self._wrap = wrap  # b"\x12": as SessionRequest.step (StreamSession); b"": bare.
        self._prefixes: Dict[int, bytes] = {}

    def __call__(self, actions: bytes, extra: bytes = b"") -> bytes:
        """The request for `actions`; `extra`: further serialized fields (reset_env_indices)."""
        if extra:
            bare = self._session + b"\x12" + _encode_varint(len(actions)) + actions + extra
            return (self._wrap + _encode_varint(len(bare)) + bare) if self._wrap else bare
        prefix = self._prefixes.get(len(actions))
        if prefix is None:
            prefix = self._session + b"\x12" + _encode_varint(len(actions))
            if self._wrap:
                prefix = self._wrap + _encode_varint(len(prefix) + len(actions)) + prefix
            self._prefixes[len(actions)] = prefix
        return prefix + actions


class StepBatch:
    """A decoded StepSessionResponse: observations [n, obs_dim] and per-env arrays."""

    __slots__ = ("observations", "rewards", "terminated", "truncated", "end_reasons",
                 "lap_time_s", "progress_m", "speed_mps", "sideslip_rad", "time_s",
                 "final_observations", "reward_terms", "x_m", "y_m", "yaw_rad")

    def __init__(self, buf, obs_dim: int):
        f = _fields(buf)
        get = f.get
        self.observations = _doubles(buf, get(1, ())).reshape(-1, obs_dim)
        self.rewards = _doubles(buf, get(2, ()))
        self.terminated = np.asarray(_varints(buf, get(3, ())), dtype=bool)
        self.truncated = np.asarray(_varints(buf, get(4, ())), dtype=bool)
        self.end_reasons = _varints(buf, get(5, ()))
        self.lap_time_s = _doubles(buf, get(6, ()))
        self.progress_m = _doubles(buf, get(7, ()))
        self.speed_mps = _doubles(buf, get(8, ()))
        self.sideslip_rad = _doubles(buf, get(9, ()))
        self.time_s = _doubles(buf, get(10, ()))
        self.final_observations = _doubles(buf, get(11, ())).reshape(-1, obs_dim)
        # [num_envs, len(Session.reward_term_names)]: each env's reward in parts.
        n = len(self.rewards)
        self.reward_terms = _doubles(buf, get(13, ())).reshape(n, -1) if n else np.zeros((0, 0))
        self.x_m = _doubles(buf, get(14, ()))
        self.y_m = _doubles(buf, get(15, ()))
        self.yaw_rad = _doubles(buf, get(16, ()))


_F64 = struct.Struct("<d")
# Field number -> info key of the one-env step's doubles (besides observations and reward).
_INFO_DOUBLES = {6: "lap_time_s", 7: "progress_m", 8: "speed_mps", 9: "sideslip_rad",
                 10: "time_s"}
# What follows the observations in a one-env StepSessionResponse as the server writes it
# (fields in number order, each packed with one element): rewards, terminated, truncated,
# end_reasons (one-byte varint), lap_time_s, progress_m, speed_mps, sideslip_rad, time_s.
_ONE_ENV_TAIL = struct.Struct("<2sd2s?2s?2sB2sd2sd2sd2sd2sd")
_ONE_ENV_TAGS = (b"\x12\x08", b"\x1a\x01", b"\x22\x01", b"\x2a\x01", b"\x32\x08", b"\x3a\x08",
                 b"\x42\x08", b"\x4a\x08", b"\x52\x08")
# Field number -> info key of the one-env step's pose.
_POSE_DOUBLES = {14: "x_m", 15: "y_m", 16: "yaw_rad"}
# After that tail (without final_observations: RemoteEnv has no auto reset): obs_dim (a one-byte
# varint), reward_terms (n doubles, packed), x_m, y_m, yaw_rad. By n: (struct, tags).
_ONE_ENV_RESTS: Dict[int, Tuple[struct.Struct, tuple]] = {}


def _one_env_rest(n: int) -> Tuple[struct.Struct, tuple]:
    rest = _ONE_ENV_RESTS.get(n)
    if rest is None:
        terms = f"2s{n}d" if n else ""
        tags = ((b"\x6a" + bytes([8 * n]),) if n else ()) + (b"\x72\x08", b"\x7a\x08",
                                                           b"\x82\x01\x08")
        rest = struct.Struct(f"<BB{terms}2sd2sd3sd"), tags
        _ONE_ENV_RESTS[n] = rest
    return rest


def _one_env_extras(buf, start: int, names, info: Dict[str, Any]) -> None:
    """Adds reward_terms ({name: value}) and x_m, y_m, yaw_rad from the fields after time_s."""
    n = len(names)
    if n < 16:
        rest, tags = _one_env_rest(n)
        if len(buf) == start + rest.size:
            # (0x60, obs_dim, [terms tag, *terms], x tag, x, y tag, y, yaw tag, yaw)
            t = rest.unpack_from(buf, start)
            k = 3 + n if n else 2  # The x_m tag.
            if t[0] == 0x60 and t[1] < 0x80 and (not n or t[2] == tags[0]) \
                    and t[k::2] == tags[-3:]:
                info["reward_terms"] = dict(zip(names, t[3:3 + n]))
                info["x_m"], info["y_m"], info["yaw_rad"] = t[k + 1], t[k + 3], t[k + 5]
                return
    _extras_from_fields(buf, _fields(buf, start), names, info)


def _extras_from_fields(buf, fields, names, info: Dict[str, Any]) -> None:
    terms = _doubles(buf, fields.get(13, ()))
    info["reward_terms"] = dict(zip(names, terms.tolist())) if len(terms) == len(names) else {}
    for number, key in _POSE_DOUBLES.items():
        items = fields.get(number, ())
        info[key] = float(_doubles(buf, items)[0]) if items else 0.0


def _decode_one(buf, term_names=()) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
    """(obs, reward, terminated, truncated, info) of a one-env StepSessionResponse, read from
    the wire bytes: struct.unpack when the bytes have the layout the server writes, else a
    general walk over the fields (_decode_one_fields). term_names: the session's
    reward_term_names, the keys of info["reward_terms"]."""
    if buf and buf[0] == 0x0A:
        length, i = _varint(buf, 1)
        end = i + length
        if len(buf) >= end + _ONE_ENV_TAIL.size:
            t = _ONE_ENV_TAIL.unpack_from(buf, end)
            if t[0::2] == _ONE_ENV_TAGS:
                obs = np.frombuffer(buf, dtype="<f8", count=length // 8, offset=i).copy()
                info = {"end_reason": END_REASONS.get(t[7], "none"), "lap_time_s": t[9],
                        "progress_m": t[11], "speed_mps": t[13], "sideslip_rad": t[15],
                        "time_s": t[17]}
                _one_env_extras(buf, end + _ONE_ENV_TAIL.size, term_names, info)
                return obs, t[1], t[3], t[5], info
    return _decode_one_fields(buf, term_names)


def _decode_one_fields(buf, term_names=()) -> Tuple[np.ndarray, float, bool, bool,
                                                    Dict[str, Any]]:
    """_decode_one for any valid encoding (fields in any order, packed or not)."""
    obs = None
    reward = 0.0
    terminated = truncated = False
    info: Dict[str, Any] = {"end_reason": "none", "lap_time_s": 0.0, "progress_m": 0.0,
                            "speed_mps": 0.0, "sideslip_rad": 0.0, "time_s": 0.0}
    fields = _fields(buf)
    for field, items in fields.items():
        if field == 1:
            obs = _doubles(buf, items)
        elif field == 2:
            reward = float(_doubles(buf, items)[0])
        elif field in _INFO_DOUBLES:
            info[_INFO_DOUBLES[field]] = float(_doubles(buf, items)[0])
        elif field == 3:
            terminated = bool(_varints(buf, items)[0])
        elif field == 4:
            truncated = bool(_varints(buf, items)[0])
        elif field == 5:
            info["end_reason"] = END_REASONS.get(int(_varints(buf, items)[0]), "none")
    _extras_from_fields(buf, fields, term_names, info)
    return (obs if obs is not None else np.zeros(0)), reward, terminated, truncated, info


# ----- transports -------------------------------------------------------------------------------
# A transport carries one session's resets and steps: reset(ResetSessionRequest bytes) and
# step(actions as float64 bytes) return the ResetSessionResponse / StepSessionResponse bytes, or
# raise the DriftlabError the server answered.

class _Unary:
    """ResetSession and StepSession calls, bytes in and bytes out."""

    def __init__(self, client: Client, session: str):
        self._client = client
        self._requests = _StepRequests(session)
        self._step = client.channel.unary_unary(_SERVICE + "StepSession")
        self._reset = client.channel.unary_unary(_SERVICE + "ResetSession")

    def reset(self, request: bytes) -> bytes:
        return self._client.call(self._reset, request)

    def step(self, actions: bytes, extra: bytes = b"") -> bytes:
        return self._client.call(self._step, self._requests(actions, extra))

    def close(self) -> None:
        pass


def _session_response(raw: bytes, expected: int) -> bytes:
    """The ResetSessionResponse (expected 1) or StepSessionResponse (2) bytes inside a
    SessionResponse; raises its in-band error."""
    if not raw:
        raise ValueError("an empty SessionResponse")
    tag, i = _varint(raw, 0)
    length, i = _varint(raw, i)
    field = tag >> 3
    if field == 3:
        raise from_status(status_pb2.Status.FromString(raw[i:i + length]))
    if field != expected or (tag & 7) != 2:
        raise ValueError(f"a SessionResponse with field {field} answers a request of "
                         f"field {expected}")
    return raw[i:i + length]


class _EndedStream(grpc.RpcError):
    """The final status of a stream that ended early, as from_rpc_error reads it."""

    def __init__(self, code, details, trailers):
        super().__init__()
        self._code, self._details, self._trailers = code, details, trailers

    def code(self):
        return self._code or grpc.StatusCode.UNKNOWN

    def details(self):
        return self._details or "the session stream ended"

    def trailing_metadata(self):
        return self._trailers


class _CoreStream:
    """StreamSession on one grpc-core call driven from the caller's thread: a request is one
    batch (send the message, receive the answer) and one wait on the call's own completion
    queue. This is how grpcio runs its blocking unary calls (a "segregated call"), through its
    internal cygrpc API; the sync API's streams instead hand every message to and from threads
    of their own (_SyncStream), and grpc.aio to its poller thread and the event loop, which
    costs more than the step itself (bench_remote_env.py)."""

    def __init__(self, client: Client, session: str):
        cy = _cygrpc
        self._requests = _StepRequests(session, wrap=b"\x12")
        self._send = cy.SendMessageOperation
        self._receive = cy.ReceiveMessageOperation
        self._receive_message = cy.OperationType.receive_message
        self._receive_status = cy.OperationType.receive_status_on_client
        self._status = None  # (code, details, trailing metadata) once the call has ended.
        # On the client's channel itself, below its interceptor: the call's metadata (the
        # authorization header) goes in the initial metadata here.
        self._call = client.core_channel._channel.segregated_call(
            cy.PropagationConstants.GRPC_PROPAGATE_DEFAULTS,
            (_SERVICE + "StreamSession").encode(), None, None, (), None,
            (((cy.SendInitialMetadataOperation(tuple(client.call_metadata), 0),), None),
             ((cy.ReceiveInitialMetadataOperation(0),), None),
             ((cy.ReceiveStatusOnClientOperation(0),), None)),
            cy.build_census_context())

    def _events_until(self, kind):
        """Waits for the call's events up to one holding an operation of `kind`; returns that
        operation (None if the call ended first)."""
        while True:
            found = None
            for op in self._call.next_event().batch_operations:
                t = op.type()
                if t == kind:
                    found = op
                if t == self._receive_status:
                    self._status = (op.code(), op.details(), op.trailing_metadata())
            if found is not None or self._status is not None:
                return found

    def _roundtrip(self, request: bytes) -> bytes:
        if self._status is None:
            self._call.operate((self._send(request, 0), self._receive(0)), None)
            op = self._events_until(self._receive_message)
            message = op.message() if op is not None else None
            if message is not None:
                return message
            if self._status is None:  # The server closed its side: the status follows.
                self._events_until(self._receive_status)
        code, details, trailers = self._status
        raise from_rpc_error(_EndedStream(_CODES.get(code), details, trailers))

    def reset(self, request: bytes) -> bytes:
        raw = self._roundtrip(b"\x0a" + _encode_varint(len(request)) + request)
        return _session_response(raw, 1)

    def step(self, actions: bytes, extra: bytes = b"") -> bytes:
        return _session_response(self._roundtrip(self._requests(actions, extra)), 2)

    def close(self) -> None:
        if self._status is None:
            self._call.operate((_cygrpc.SendCloseFromClientOperation(0),), None)
            self._events_until(self._receive_status)


class _SyncStream:
    """StreamSession with grpcio's public sync API: requests fed to the call's request
    iterator from a queue, answers read from its response iterator. The fallback of
    _CoreStream where grpcio's internal API differs."""

    def __init__(self, client: Client, session: str):
        self._requests = _StepRequests(session, wrap=b"\x12")
        self._queue: "queue.SimpleQueue" = queue.SimpleQueue()
        method = client.channel.stream_stream(_SERVICE + "StreamSession")  # bytes in and out
        self._responses = method(iter(self._queue.get, None))

    def _roundtrip(self, request: bytes) -> bytes:
        self._queue.put(request)
        try:
            return next(self._responses)
        except grpc.RpcError as err:
            raise from_rpc_error(err) from None
        except StopIteration:
            raise from_rpc_error(_EndedStream(self._responses.code(), self._responses.details(),
                                              self._responses.trailing_metadata())) from None

    def reset(self, request: bytes) -> bytes:
        raw = self._roundtrip(b"\x0a" + _encode_varint(len(request)) + request)
        return _session_response(raw, 1)

    def step(self, actions: bytes, extra: bytes = b"") -> bytes:
        return _session_response(self._roundtrip(self._requests(actions, extra)), 2)

    def close(self) -> None:
        self._queue.put(None)
        try:
            for _ in self._responses:  # The server ends the call once the requests end.
                pass
        except grpc.RpcError:
            pass


def _core_available() -> bool:
    """Whether grpcio's internal API has what _CoreStream uses (grpcio 1.51 does)."""
    return _cygrpc is not None and all(
        hasattr(_cygrpc, name) for name in (
            "SegregatedCall", "SendMessageOperation", "ReceiveMessageOperation",
            "SendInitialMetadataOperation", "ReceiveInitialMetadataOperation",
            "ReceiveStatusOnClientOperation", "SendCloseFromClientOperation",
            "PropagationConstants", "OperationType", "build_census_context")) and hasattr(
        getattr(grpc, "_channel", None), "Channel")


def _stream(client: Client, session: str):
    if _core_available() and hasattr(client.core_channel, "_channel"):
        return _CoreStream(client, session)
    return _SyncStream(client, session)


# transport name -> factory(client, session name) of the session's transport. "stream-sync" is
# the fallback of "stream", selectable for tests and benchmarks.
TRANSPORTS = {"stream": _stream, "unary": _Unary, "stream-sync": _SyncStream}


# ----- reset options ----------------------------------------------------------------------------

# reset(options=) keys -> what each does (docs/env.md, "Reset options").
RESET_OPTIONS = {
    "start_s_m": "start at this arc length of the track's centreline, [0, track_length_m)",
    "start_fraction": "start at this fraction of the lap, [0, 1)",
    "random_start": "True: start at a point drawn from the seed (closed tracks); False: the line",
    "reference": '"centreline" or a stored plan ("plans/7", 7, a plan Job): the new reference',
    "reference_plan": 'a stored plan ("plans/7", 7, a plan Job): the new reference',
    "surface": 'the plant\'s new surface ("gravel", "surfaces/gravel")',
}
# Reset response fields -> reset info keys: where each listed env's episode starts.
_RESET_DOUBLES = {3: "track_s_m", 4: "centreline_offset_m", 5: "x_m", 6: "y_m", 7: "yaw_rad",
                  8: "speed_mps"}


def _bad_option(key: str, description: str) -> InvalidArgument:
    field = f"options.{key}"
    return InvalidArgument(grpc.StatusCode.INVALID_ARGUMENT, f"{field}: {description}",
                           [(field, description)])


def reset_options(options: Optional[Dict[str, Any]]) -> Optional[Any]:
    """Gymnasium's reset(options=) as a ResetOptions message (None when there is nothing to
    send). Keys: RESET_OPTIONS; a key set to None is left out. An unknown key, or a value of the
    wrong type, raises InvalidArgument naming options.KEY (and listing the known keys); the
    server checks the ranges."""
    if options is None:
        return None
    if not isinstance(options, dict):
        raise TypeError(f"reset options must be a dict, not {type(options).__name__}")
    unknown = sorted(str(k) for k in options if k not in RESET_OPTIONS)
    if unknown:
        raise _bad_option(unknown[0], f"unknown reset option {unknown[0]!r}; the known ones are "
                                      f"{', '.join(RESET_OPTIONS)}")
    given = {k: v for k, v in options.items() if v is not None}
    if not given:
        return None
    msg = pb.ResetOptions()
    for key in ("start_s_m", "start_fraction"):
        if key in given:
            value = given[key]
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer,
                                                                 np.floating)):
                raise _bad_option(key, f"must be a number of metres, not {value!r}"
                                  if key == "start_s_m" else f"must be a number, not {value!r}")
            setattr(msg, key, float(value))
    if "random_start" in given:
        if not isinstance(given["random_start"], (bool, np.bool_)):
            raise _bad_option("random_start", f"must be True or False, not "
                                              f"{given['random_start']!r}")
        msg.random_start = bool(given["random_start"])
    if "reference" in given and "reference_plan" in given:
        raise _bad_option("reference_plan", "give reference or reference_plan, not both")
    if "reference" in given or "reference_plan" in given:
        key = "reference" if "reference" in given else "reference_plan"
        value = given[key]
        if key == "reference" and isinstance(value, str) and (
                value == "centreline" or not (value.isdigit() or "/" in value)):
            msg.reference = value  # "centreline", or a word the server names as neither.
        else:
            try:
                msg.reference = resource_name("plans", value)
            except TypeError as err:
                raise _bad_option(key, str(err)) from None
    if "surface" in given:
        try:
            msg.surface = resource_name("surfaces", given["surface"])
        except TypeError as err:
            raise _bad_option("surface", str(err)) from None
    return msg


# ----- sessions ---------------------------------------------------------------------------------

class _Session:
    """One server session and its transport; deletes itself on close."""

    def __init__(self, client, transport: str, **config):
        if transport not in TRANSPORTS:
            raise ValueError(f"transport must be one of {', '.join(TRANSPORTS)}, "
                             f"not {transport!r}")
        self.closed = True
        self._own_client = not isinstance(client, Client)
        self.client = Client(client) if self._own_client else client
        cfg = pb.SessionConfig(
            track=track_source(config.pop("track")),
            reference_plan=resource_name("plans", config.pop("reference_plan")),
            surface=resource_name("surfaces", config.pop("surface")),
            preset=enum_number(pb.Preset.DESCRIPTOR, config.pop("preset"),
                               "session.config.preset"))
        for key, value in config.items():
            if value is not None:
                setattr(cfg, key, value)
        self.spec = Session(self.client.call(
            self.client.session_service.CreateSession,
            pb.CreateSessionRequest(session=pb.Session(config=cfg))))
        self.name = self.spec.name
        self.num_envs = self.spec.num_envs
        self.obs_dim = len(self.spec.observation_spec.low)
        self.reward_term_names = tuple(self.spec.reward_term_names)
        self.closed = False
        try:
            self._transport = TRANSPORTS[transport](self.client, self.name)
        except BaseException:
            self.close()
            raise

    def reset(self, seed: Optional[int] = None, env_indices=None,
              options: Optional[Dict[str, Any]] = None) -> Tuple[np.ndarray, Dict[str, Any]]:
        """(observations [len(env_indices) or num_envs, obs_dim], {key: array per listed env}
        of where each starts: track_s_m, centreline_offset_m, x_m, y_m, yaw_rad, speed_mps).
        options: reset_options'; a new reference or surface refreshes .spec."""
        req = pb.ResetSessionRequest(session=self.name)
        if env_indices is not None:
            req.env_indices.extend(int(i) for i in env_indices)
        if seed is not None:
            req.seed = int(seed)
        opts = reset_options(options)
        if opts is not None:
            req.options.CopyFrom(opts)
        raw = self._transport.reset(req.SerializeToString())
        fields = _fields(raw)
        starts = {key: _doubles(raw, fields.get(number, ()))
                  for number, key in _RESET_DOUBLES.items()}
        if opts is not None and (opts.reference or opts.surface):
            self.spec = self.client.get_session(self.name)
        return _doubles(raw, fields.get(1, ())).reshape(-1, self.obs_dim), starts

    @property
    def reference(self) -> str:
        """The envs' reference: "centreline" or the stored plan's name ("plans/7")."""
        return self.spec.message.config.reference_plan or "centreline"

    def step(self, actions, reset_env_indices=None) -> bytes:
        """The StepSessionResponse bytes for actions [num_envs][2] (anything numpy takes);
        reset_env_indices: envs reset instead of stepped (next-step autoreset)."""
        extra = b""
        if reset_env_indices is not None and len(reset_env_indices):
            packed = b"".join(_encode_varint(int(i)) for i in reset_env_indices)
            extra = b"\x1a" + _encode_varint(len(packed)) + packed
        return self._transport.step(np.asarray(actions, dtype=np.float64).tobytes(), extra)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        transport = getattr(self, "_transport", None)
        if transport is not None:
            try:
                transport.close()
            except Exception:  # The stream is gone already.
                pass
        try:
            self.client.delete_session(self.name)
        except Exception:  # Already expired or the server is gone: nothing to release.
            pass
        if self._own_client:
            self.client.close()


class RemoteEnv(_gym.Env if _gym is not None else object):
    """One drift environment on the server.

    client: a Client or "host:port" (default: Client()). track: a built-in name ("senato"), a
    CSV as (csv_name, csv_text) or a path. reference_plan: a stored plan ("plans/7", 7 or the
    plan Job); None: the centreline with a speed profile. preset: the env of a training preset
    (default mlt-tgrl's). seed: the seed of resets without one (default 1). max_steps: the
    truncation limit (default 3x the reference time + 10 s). classical_env: throttle in [0, 1]
    and no action smoothing (for scripted controllers). random_start: start episodes at a point
    drawn from the seed, as the trainer does. transport: "stream" (one StreamSession for the
    env's life; default) or "unary" (a StepSession call per step): same results. surface: the
    plant's tyre-road surface ("gravel", "surfaces/gravel"; default tarmac); a reference_plan
    made on another surface is refused (InvalidArgument naming session.config.surface) unless
    allow_surface_mismatch. The session's surface is `surface` (as the server names it).
    """

    metadata = {"render_modes": []}

    def __init__(self, client=None, track: TrackLike = "senato",
                 reference_plan: Optional[Ref] = None, preset=None, seed: Optional[int] = None,
                 max_steps: Optional[int] = None, randomise: bool = False,
                 action_latency: bool = False, classical_env: bool = False,
                 random_start: bool = False, transport: str = "stream",
                 surface: Optional[Ref] = None, allow_surface_mismatch: bool = False):
        self._s = _Session(client, transport, track=track,
                           reference_plan=reference_plan, preset=preset, seed=seed,
                           max_steps=max_steps, randomise=randomise,
                           action_latency=action_latency, auto_reset=False,
                           classical_env=classical_env, random_start=random_start,
                           surface=surface, allow_surface_mismatch=allow_surface_mismatch)
        spec = self._s.spec
        self.transport = transport
        self.session = spec
        self.surface = spec.surface
        self.observation_space = _space(spec.observation_spec)
        self.action_space = _space(spec.action_spec)
        self.control_period_s = spec.control_period_s
        self.reference_lap_time_s = spec.reference_lap_time_s
        self.track_length_m = spec.track_length_m

    @property
    def session_name(self) -> str:
        """The server session's name ("sessions/ID")."""
        return self._s.name

    @property
    def reference(self) -> str:
        """The reference the env tracks: "centreline" or a stored plan ("plans/7")."""
        return self._s.reference

    def _refresh(self) -> None:
        """The session's attributes after a reset that may have changed them."""
        spec = self._s.spec
        self.session = spec
        self.surface = spec.surface
        self.reference_lap_time_s = spec.reference_lap_time_s

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None):
        """Starts an episode; a seed makes it reproducible (friction, mass, start).

        options (Gymnasium's; docs/env.md, "Reset options"): start_s_m (arc length on the
        track's centreline), start_fraction (of the lap) or random_start (True / False) for this
        episode's start; reference ("centreline" or "plans/7"; also reference_plan) and surface
        ("gravel"), which the session keeps from then on. An unknown key, or a bad value, raises
        InvalidArgument naming options.KEY. info: session, where the episode starts (track_s_m,
        centreline_offset_m, x_m, y_m, yaw_rad, speed_mps), surface and reference."""
        if _gym is not None:
            super().reset(seed=seed)
        obs, starts = self._s.reset(seed, options=options)
        self._refresh()
        info: Dict[str, Any] = {"session": self._s.name}
        info.update({k: float(v[0]) for k, v in starts.items() if len(v)})
        info["surface"], info["reference"] = self.surface, self._s.reference
        return obs[0], info

    def step(self, action):
        """(obs float64 (obs_dim,), reward, terminated, truncated, info) with info end_reason
        ("none" while running, "goal", "collision", ...), lap_time_s, progress_m, speed_mps,
        sideslip_rad, time_s, x_m, y_m, yaw_rad (the car's pose) and reward_terms: the reward
        in parts, {"lateral", "heading", "sideslip", "speed", "end": value}, summing to the
        reward (docs/env.md, "Reward terms")."""
        return _decode_one(self._s.step(action), self._s.reward_term_names)

    def close(self):
        self._s.close()

    def __del__(self):
        try:
            self._s.close()
        except Exception:
            pass


AUTORESET_MODES = ("same-step", "next-step")


def autoreset_mode_name(mode: Any) -> str:
    """"same-step" or "next-step" for any spelling of a vector env's autoreset mode:
    gymnasium.vector.AutoresetMode.NEXT_STEP (or its value "NextStep"), "next-step",
    "next_step", "NEXT_STEP"; ValueError for another (DISABLED included)."""
    text = str(getattr(mode, "value", mode))
    key = text.replace("_", "").replace("-", "").lower()
    names = {"samestep": "same-step", "nextstep": "next-step"}
    if key not in names:
        raise ValueError(f"autoreset_mode must be one of {', '.join(AUTORESET_MODES)} "
                         f"(or gymnasium's AutoresetMode.SAME_STEP / NEXT_STEP), not {mode!r}")
    return names[key]


class VectorRemoteEnv:
    """num_envs environments stepped together by one call. When an env's episode ends it is
    reset automatically, as autoreset_mode says:
      "same-step" (default): by the server in the step that ends it: the returned observation is
        the new episode's, the last one is in info["final_observation"][i], with
        info["_final_observation"][i] True (Gymnasium >= 1.1's SAME_STEP, SB3's convention).
      "next-step": in the next step, which returns the new episode's first observation with
        reward 0 and terminated and truncated False, ignoring env i's action (Gymnasium 1.0's
        NEXT_STEP); the ending step returns the last observation itself.
    Other arguments as RemoteEnv's (surface and allow_surface_mismatch included); transport
    "stream" or "unary"."""

    def __init__(self, num_envs: int, client=None, track: TrackLike = "senato",
                 reference_plan: Optional[Ref] = None, preset=None, seed: Optional[int] = None,
                 max_steps: Optional[int] = None, randomise: bool = False,
                 action_latency: bool = False, random_start: bool = False,
                 classical_env: bool = False, transport: str = "stream",
                 surface: Optional[Ref] = None, allow_surface_mismatch: bool = False,
                 autoreset_mode: Any = "same-step"):
        self.autoreset_mode = autoreset_mode_name(autoreset_mode)
        self._s = _Session(client, transport, track=track,
                           reference_plan=reference_plan, preset=preset, num_envs=num_envs,
                           seed=seed, max_steps=max_steps, randomise=randomise,
                           action_latency=action_latency,
                           auto_reset=self.autoreset_mode == "same-step",
                           classical_env=classical_env, random_start=random_start,
                           surface=surface, allow_surface_mismatch=allow_surface_mismatch)
        spec = self._s.spec
        self.num_envs = spec.num_envs
        self.transport = transport
        self.session = spec
        self.surface = spec.surface
        self.single_observation_space = _space(spec.observation_spec)
        self.single_action_space = _space(spec.action_spec)
        self.observation_space = _space(spec.observation_spec, self.num_envs)
        self.action_space = _space(spec.action_spec, self.num_envs)
        # next-step: the envs whose episode ended in the last step, reset in the next.
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    @property
    def session_name(self) -> str:
        return self._s.name

    @property
    def reference(self) -> str:
        """The reference the envs track: "centreline" or a stored plan ("plans/7")."""
        return self._s.reference

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None):
        """Resets every env (env i with seed + i); observations [num_envs, obs_dim]. options:
        as RemoteEnv.reset's, for every env. info: where each starts (track_s_m,
        centreline_offset_m, x_m, y_m, yaw_rad, speed_mps: [num_envs] arrays), surface and
        reference."""
        obs, starts = self._s.reset(seed, options=options)
        self._autoreset[:] = False
        spec = self._s.spec
        self.session, self.surface = spec, spec.surface
        info: Dict[str, Any] = {k: v for k, v in starts.items() if len(v)}
        info["surface"], info["reference"] = self.surface, self._s.reference
        return obs, info

    def step(self, actions):
        resets = np.flatnonzero(self._autoreset) if self._autoreset.any() else None
        b = StepBatch(self._s.step(actions, resets), self._s.obs_dim)
        ended = b.terminated | b.truncated
        if self.autoreset_mode == "next-step":
            self._autoreset = ended.copy()
        info = {"end_reason": _end_reason_labels(b.end_reasons),
                "lap_time_s": b.lap_time_s, "progress_m": b.progress_m,
                "speed_mps": b.speed_mps, "sideslip_rad": b.sideslip_rad, "time_s": b.time_s,
                "x_m": b.x_m, "y_m": b.y_m, "yaw_rad": b.yaw_rad}
        names = self._s.reward_term_names
        if b.reward_terms.shape[1:] == (len(names),):
            # {name: [num_envs]}; an env's parts sum to its reward.
            info["reward_terms"] = {n: b.reward_terms[:, k] for k, n in enumerate(names)}
        if ended.any() and self.autoreset_mode == "same-step":
            final = np.empty(self.num_envs, dtype=object)
            for k, i in enumerate(np.flatnonzero(ended)):
                final[i] = b.final_observations[k]
            info["final_observation"] = final
            info["_final_observation"] = ended
        return b.observations, b.rewards, b.terminated, b.truncated, info

    def close(self):
        self._s.close()

    def __del__(self):
        try:
            self._s.close()
        except Exception:
            pass


# ----- laps driven from Python ------------------------------------------------------------------

class LapRecord:
    """A RemoteEnv episode as a lap for Client.save_lap: columns {name: float64 array} (time_s,
    x_m, y_m, yaw_rad, speed_mps, sideslip_rad, progress_m, heading_error_rad, lateral_error_m,
    reward; one row per step), track ("tracks/senato"; "" for an uploaded CSV, which the store
    does not take), surface, end_reason ("none" while running, "goal", ...), lap_time_s (on
    "goal") and episode_return."""

    def __init__(self, columns, track, surface, end_reason, lap_time_s):
        self.columns: Dict[str, np.ndarray] = columns
        self.track: str = track
        self.surface: str = surface
        self.end_reason: str = end_reason
        self.lap_time_s: float = lap_time_s
        self.episode_return = float(columns["reward"].sum()) if "reward" in columns else 0.0

    def __repr__(self):
        rows = len(self.columns.get("time_s", ()))
        return (f"LapRecord(track={self.track!r}, rows={rows}, end_reason={self.end_reason!r}, "
                f"lap_time_s={self.lap_time_s:.3f})")


class LapRecorder:
    """Records a RemoteEnv's steps, from its observation and info, into a LapRecord:

        rec = LapRecorder(env)
        obs, info = env.reset(seed=1)
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            rec.add(obs, reward, info)
            if terminated or truncated:
                break
        client.save_lap(rec.record(), method="python:my-policy")
    """

    _INFO = ("time_s", "x_m", "y_m", "yaw_rad", "speed_mps", "sideslip_rad", "progress_m")

    def __init__(self, env: "RemoteEnv"):
        names = list(env.session.observation_spec.names)
        self._psi = names.index("e_psi_rad")
        self._ey = names.index("e_y_m")
        config = env.session.message.config
        self._track = config.track.track if config.track.WhichOneof("source") == "track" else ""
        self._surface = env.surface
        self._rows: Dict[str, list] = {k: [] for k in self._INFO + (
            "heading_error_rad", "lateral_error_m", "reward")}
        self._end_reason = "none"
        self._lap_time_s = 0.0

    def add(self, obs, reward: float, info: Dict[str, Any]) -> None:
        """One step: what RemoteEnv.step returned."""
        rows = self._rows
        for key in self._INFO:
            rows[key].append(float(info[key]))
        rows["heading_error_rad"].append(float(obs[self._psi]))
        rows["lateral_error_m"].append(float(obs[self._ey]))
        rows["reward"].append(float(reward))
        self._end_reason = info["end_reason"]
        self._lap_time_s = float(info["lap_time_s"]) if self._end_reason == "goal" else 0.0

    def record(self) -> LapRecord:
        return LapRecord({k: np.asarray(v, dtype=np.float64) for k, v in self._rows.items()},
                         self._track, self._surface, self._end_reason, self._lap_time_s)


def record_lap(env: "RemoteEnv", policy, seed: Optional[int] = None,
               max_steps: int = 100000) -> LapRecord:
    """Drives one episode of `env` with policy(obs) -> action and records it (LapRecorder)."""
    rec = LapRecorder(env)
    obs, _ = env.reset(seed=seed)
    for _ in range(max_steps):
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        rec.add(obs, reward, info)
        if terminated or truncated:
            break
    return rec.record()
