"""Errors raised by the client: the server's status code and message, as Python exceptions."""
import grpc


class DriftlabError(Exception):
    """A failed call. `code` is the grpc.StatusCode, `message` the server's explanation."""

    def __init__(self, code, message):
        super().__init__(f"{code.name}: {message}")
        self.code = code
        self.message = message


class InvalidArgument(DriftlabError, ValueError):
    """The request was malformed or out of range; the message names the field."""


class NotFound(DriftlabError, LookupError):
    """An unknown id or track."""


class FailedPrecondition(DriftlabError, RuntimeError):
    """The call is valid but not in this state (step before reset, result of a running job)."""


class ResourceExhausted(DriftlabError, RuntimeError):
    """A queue or quota is full."""


class Unavailable(DriftlabError, ConnectionError):
    """The server is unreachable or draining."""


class JobFailed(RuntimeError):
    """A job ended FAILED, CANCELLED or INTERRUPTED while being waited for."""

    def __init__(self, job):
        super().__init__(f"job {job.id} ended {job_state_name(job.state)}: {job.error}")
        self.job = job


def job_state_name(state):
    """'queued', 'running', 'succeeded', 'failed', 'cancelled' or 'interrupted'."""
    from driftlab._stubs import pb
    return pb.JobState.Name(state).replace("JOB_STATE_", "").lower()


_BY_CODE = {
    grpc.StatusCode.INVALID_ARGUMENT: InvalidArgument,
    grpc.StatusCode.NOT_FOUND: NotFound,
    grpc.StatusCode.FAILED_PRECONDITION: FailedPrecondition,
    grpc.StatusCode.RESOURCE_EXHAUSTED: ResourceExhausted,
    grpc.StatusCode.UNAVAILABLE: Unavailable,
}


def from_rpc_error(err):
    cls = _BY_CODE.get(err.code(), DriftlabError)
    return cls(err.code(), err.details() or "")
