"""Errors raised by the client: the server's status, as Python exceptions.

Every failed call raises a DriftlabError subclass chosen by the gRPC status code. It carries the
code, the server's message and, for INVALID_ARGUMENT, the google.rpc.BadRequest field violations
that the server puts in the `grpc-status-details-bin` trailer: `err.violations` is a list of
FieldViolation(field, description), e.g. [("job.spec.plan.ds_m", "must be in [0.1, 20], got 50")].
"""
from __future__ import annotations

from typing import Iterable, List, NamedTuple, Optional, Sequence, Tuple

import grpc

_STATUS_DETAILS_KEY = "grpc-status-details-bin"
_BAD_REQUEST_TYPE = "google.rpc.BadRequest"
_CODES = {code.value[0]: code for code in grpc.StatusCode}


class FieldViolation(NamedTuple):
    """One bad field of a request: its request-relative path and what is wrong with it."""
    field: str
    description: str


class DriftlabError(Exception):
    """A failed call. `code` is the grpc.StatusCode, `message` the server's explanation and
    `violations` the bad fields (FieldViolation(field, description); empty unless the server
    named them)."""

    def __init__(self, code: grpc.StatusCode, message: str,
                 violations: Sequence[Tuple[str, str]] = ()):
        super().__init__(f"{code.name}: {message}")
        self.code = code
        self.message = message
        self.violations: List[FieldViolation] = [FieldViolation(*v) for v in violations]
        # What to do about it, from the Client (a refused token, a failed TLS handshake); also
        # in str(err).
        self.hint: str = ""

    @property
    def fields(self) -> List[str]:
        """The bad fields' paths, in the server's order."""
        return [v.field for v in self.violations]


class InvalidArgument(DriftlabError, ValueError):
    """The request was malformed or out of range; `violations` names each bad field."""


class NotFound(DriftlabError, LookupError):
    """An unknown job, run, plan, lap, session or track."""


class FailedPrecondition(DriftlabError, RuntimeError):
    """The call is valid but not in this state (a step before a reset, cancelling an ended job)."""


class ResourceExhausted(DriftlabError, RuntimeError):
    """A queue or quota is full."""


class Unavailable(DriftlabError, ConnectionError):
    """The server is unreachable or draining, or the TLS handshake failed (a CA that did not
    sign the server's certificate, a name it does not hold, a client certificate missing)."""


class Unauthenticated(DriftlabError, PermissionError):
    """The server wants a bearer token and got none, or one it does not know."""


class PermissionDenied(DriftlabError, PermissionError):
    """The token's scope (read < run < admin) does not allow the call."""


class JobFailed(RuntimeError):
    """A job ended FAILED, CANCELLED or INTERRUPTED while it was waited for. `job` is the final
    Job; `code` (grpc.StatusCode) and `message` are its error (CANCELLED when cancelled, ABORTED
    when interrupted)."""

    def __init__(self, job):
        error = job.error
        self.job = job
        self.code: Optional[grpc.StatusCode] = error.code if error is not None else None
        self.message: str = error.message if error is not None else ""
        super().__init__(f"{job.name} ended {job.state}"
                         + (f": {self.code.name}: {self.message}" if error is not None else ""))


def job_state_name(state) -> str:
    """'queued', 'running', 'succeeded', 'failed', 'cancelled' or 'interrupted', from a JobState
    number or a name in either form."""
    from driftlab._stubs import pb
    if isinstance(state, str):
        return state.lower().replace("job_state_", "")
    return pb.JobState.Name(state).replace("JOB_STATE_", "").lower()


_BY_CODE = {
    grpc.StatusCode.INVALID_ARGUMENT: InvalidArgument,
    grpc.StatusCode.NOT_FOUND: NotFound,
    grpc.StatusCode.FAILED_PRECONDITION: FailedPrecondition,
    grpc.StatusCode.RESOURCE_EXHAUSTED: ResourceExhausted,
    grpc.StatusCode.UNAVAILABLE: Unavailable,
    grpc.StatusCode.UNAUTHENTICATED: Unauthenticated,
    grpc.StatusCode.PERMISSION_DENIED: PermissionDenied,
}


def status_code(number: int) -> grpc.StatusCode:
    """The grpc.StatusCode of a google.rpc.Status code number (UNKNOWN for an unknown number)."""
    return _CODES.get(number, grpc.StatusCode.UNKNOWN)


def bad_request_violations(details: Iterable) -> List[FieldViolation]:
    """The field violations of every google.rpc.BadRequest among a google.rpc.Status's details
    (google.protobuf.Any messages)."""
    out = []
    for any_msg in details:
        if any_msg.type_url.rsplit("/", 1)[-1] != _BAD_REQUEST_TYPE:
            continue
        from driftlab._stubs import error_details_pb2
        bad = error_details_pb2.BadRequest()
        if any_msg.Unpack(bad):
            out.extend(FieldViolation(v.field, v.description) for v in bad.field_violations)
    return out


def error(code: grpc.StatusCode, message: str,
          violations: Sequence[Tuple[str, str]] = ()) -> DriftlabError:
    """The DriftlabError subclass for `code`."""
    return _BY_CODE.get(code, DriftlabError)(code, message, violations)


def from_status(status) -> DriftlabError:
    """The exception for a google.rpc.Status message (an in-band error of StreamSession)."""
    return error(status_code(status.code), status.message, bad_request_violations(status.details))


def from_rpc_error(err: grpc.RpcError) -> DriftlabError:
    """The exception for a failed call: code, message, and the BadRequest violations parsed from
    the `grpc-status-details-bin` trailer (a serialized google.rpc.Status)."""
    code = err.code() if hasattr(err, "code") else grpc.StatusCode.UNKNOWN
    message = (err.details() if hasattr(err, "details") else str(err)) or ""
    violations: List[FieldViolation] = []
    trailers = err.trailing_metadata() if hasattr(err, "trailing_metadata") else None
    for key, value in trailers or ():
        if key == _STATUS_DETAILS_KEY:
            from driftlab._stubs import status_pb2
            try:
                violations = bad_request_violations(status_pb2.Status.FromString(value).details)
            except Exception:  # A malformed trailer: keep the code and the message.
                violations = []
    return error(code, message, violations)
