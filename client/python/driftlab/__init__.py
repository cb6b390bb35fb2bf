"""driftlab: the Python client of the driftlab server.

    from driftlab import Client, RemoteEnv
    client = Client()                       # $DRIFTLAB_SERVER or 127.0.0.1:50051
    client = Client("db.example:50051", ca="ca.crt", token_file="token.txt")  # TLS, token
    job = client.wait(client.submit_plan(track="senato"))
    plan = client.get_plan(job.plan)        # plan.nodes["speed_mps"] is a numpy array
    env = RemoteEnv(client, track="senato", reference_plan=job.plan)
    obs, info = env.reset(seed=1)
    obs, reward, terminated, truncated, info = env.step([0.0, 0.7])

Run with Debian's interpreter (/usr/bin/python3), which has python3-grpcio, python3-protobuf and
python3-numpy.
"""
from driftlab.client import (Client, Job, JobEvent, Lap, Plan, Run, RpcStatus, Session, Study,
                             StudyCell, Surface, View, job_state_name, resource_name)
from driftlab.env import Box, RemoteEnv, VectorRemoteEnv
from driftlab.adapters import register_gymnasium as _register_gymnasium
from driftlab.errors import (DriftlabError, FailedPrecondition, FieldViolation, InvalidArgument,
                             JobFailed, NotFound, PermissionDenied, ResourceExhausted,
                             Unauthenticated, Unavailable)

__all__ = [
    "Client", "Job", "JobEvent", "Plan", "Lap", "Run", "RpcStatus", "Session", "Study",
    "StudyCell", "Surface", "View", "job_state_name", "resource_name", "Box", "RemoteEnv",
    "VectorRemoteEnv", "DriftlabError", "FieldViolation", "InvalidArgument", "NotFound",
    "FailedPrecondition", "ResourceExhausted", "Unavailable", "Unauthenticated",
    "PermissionDenied", "JobFailed",
]

# gymnasium.make("driftlab/Drift-v0", ...) when gymnasium is importable (driftlab.adapters).
_register_gymnasium()
