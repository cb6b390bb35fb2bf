"""driftlab: the Python client of the driftlab server.

    from driftlab import Client, RemoteEnv
    client = Client()                       # $DRIFTLAB_SERVER or 127.0.0.1:50051
    job = client.wait(client.submit_plan(track="senato").id)
    plan = client.get_plan(job.plan_id)     # plan.nodes["speed_mps"] is a numpy array
    env = RemoteEnv(client, track="senato", reference_plan_id=job.plan_id)
    obs, info = env.reset(seed=1)
    obs, reward, terminated, truncated, info = env.step([0.0, 0.7])

Run with Debian's interpreter (/usr/bin/python3), which has python3-grpcio, python3-protobuf and
python3-numpy.
"""
from driftlab.client import Client, Lap, Plan, job_state_name
from driftlab.env import Box, RemoteEnv, VectorRemoteEnv
from driftlab.errors import (DriftlabError, FailedPrecondition, InvalidArgument, JobFailed,
                             NotFound, ResourceExhausted, Unavailable)

__all__ = [
    "Client", "Plan", "Lap", "job_state_name", "Box", "RemoteEnv", "VectorRemoteEnv",
    "DriftlabError", "InvalidArgument", "NotFound", "FailedPrecondition", "ResourceExhausted",
    "Unavailable", "JobFailed",
]
