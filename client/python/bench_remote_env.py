#!/usr/bin/python3
"""Python client throughput against a running server (docs/benchmarks.md): RemoteEnv steps/s
(one env) and VectorRemoteEnv env-steps/s, per transport.

    ./driftlab serve &
    /usr/bin/python3 client/python/bench_remote_env.py [--server HOST:PORT] [--seconds 5]
        [--transport stream,unary] [--vector 16,64,256] [--rounds 1]
        [--ca FILE] [--token-file FILE] ...   (the connection flags of driftlab.connection)

Transports (issue 10): the client's "stream" (StreamSession on one grpc-core call driven from
the caller's thread, driftlab.env._CoreStream) and "unary" (a StepSession call per step); its
fallback "stream-sync" (the sync API's StreamSession, requests fed to its iterator from a
queue); and, kept here for comparison, "stream-aio" (grpc.aio on a private event loop:
call.write() then call.read() per step) and "stream-aio-overlap" (the read posted before the
write).
"""
import argparse
import asyncio
import os
import sys
import time

import grpc
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from driftlab import Client, RemoteEnv, VectorRemoteEnv  # noqa: E402
from driftlab import env as _env  # noqa: E402
from driftlab import connection  # noqa: E402
from driftlab.errors import from_rpc_error  # noqa: E402


class AioStream:
    """StreamSession over grpc.aio on a private event loop, driven from the caller's thread: a
    request is `await call.write()` then `await call.read()` in one loop.run_until_complete."""

    def __init__(self, client, session):
        self._requests = _env._StepRequests(session, wrap=b"\x12")
        self._loop = asyncio.new_event_loop()
        self._channel = None
        self._call = None
        self._run(self._open(client))

    async def _open(self, client):
        # The channel binds to the running loop: create it on ours. The client's TLS settings,
        # and its token as the call's metadata.
        self._channel = client.aio_channel()
        self._call = self._channel.stream_stream(_env._SERVICE + "StreamSession")(
            metadata=client.call_metadata)  # bytes in and out

    def _run(self, coro):
        # If the caller's thread runs a loop already (a notebook), set it aside while ours runs:
        # asyncio refuses to run a loop inside another one.
        outer = asyncio.events._get_running_loop()
        if outer is not None:
            asyncio.events._set_running_loop(None)
        try:
            return self._loop.run_until_complete(coro)
        finally:
            if outer is not None:
                asyncio.events._set_running_loop(outer)

    async def _roundtrip(self, request: bytes):
        call = self._call
        try:
            await call.write(request)
            response = await call.read()
        except grpc.RpcError as err:
            raise from_rpc_error(err) from None
        except asyncio.InvalidStateError:  # Written after the call ended: its status below.
            response = grpc.aio.EOF
        if response is grpc.aio.EOF:
            raise from_rpc_error(_env._EndedStream(await call.code(), await call.details(),
                                              await call.trailing_metadata()))
        return response

    def reset(self, request: bytes) -> bytes:
        raw = self._run(self._roundtrip(b"\x0a" + _env._encode_varint(len(request)) + request))
        return _env._session_response(raw, 1)

    def step(self, actions: bytes) -> bytes:
        return _env._session_response(self._run(self._roundtrip(self._requests(actions))), 2)

    async def _close(self):
        try:
            await self._call.done_writing()
            await self._call.code()
        except Exception:  # Ended already.
            pass
        await self._channel.close()

    def close(self) -> None:
        if self._loop.is_closed():
            return
        try:
            if self._channel is not None:
                self._run(self._close())
        finally:
            self._loop.close()




class AioOverlapStream(AioStream):
    """AioStream with the read posted before the write, so that both completions can reach
    the loop in one wake-up."""

    async def _roundtrip(self, request):
        call = self._call
        read = asyncio.ensure_future(call.read())
        try:
            await call.write(request)
            response = await read
        except grpc.RpcError as err:
            raise from_rpc_error(err) from None
        if response is grpc.aio.EOF:
            raise from_rpc_error(_env._EndedStream(await call.code(), await call.details(),
                                                   await call.trailing_metadata()))
        return response


_env.TRANSPORTS.setdefault("stream-aio", AioStream)
_env.TRANSPORTS.setdefault("stream-aio-overlap", AioOverlapStream)


def rate(env, action, seconds):
    """Steps per second over `seconds` (resetting when an episode ends)."""
    env.reset(seed=1)
    for _ in range(200):  # Warm up.
        out = env.step(action)
        if np.ndim(out[2]) == 0 and (out[2] or out[3]):
            env.reset()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        out = env.step(action)
        n += 1
        if np.ndim(out[2]) == 0 and (out[2] or out[3]):
            env.reset()
    return n / (time.perf_counter() - start)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    connection.add_arguments(p)  # --server, --ca, --token-file, ...
    p.add_argument("--seconds", type=float, default=5.0, help="per measurement")
    p.add_argument("--transport", default="stream,unary",
                   help="comma-separated: " + ", ".join(_env.TRANSPORTS))
    p.add_argument("--vector", default="16,64,256",
                   help="comma-separated VectorRemoteEnv sizes ('' for none)")
    p.add_argument("--rounds", type=int, default=1,
                   help="measure the transports in turn this many times; print the medians")
    a = p.parse_args()
    client = Client(**connection.client_arguments(a))
    transports = [t for t in a.transport.split(",") if t]
    rates = {t: [] for t in transports}
    for _ in range(a.rounds):
        for t in transports:
            env = RemoteEnv(client, track="senato", classical_env=True, transport=t)
            rates[t].append(rate(env, np.array([0.0, 0.3]), a.seconds))
            env.close()
            print(f"RemoteEnv.step (1 env, {t}): {rates[t][-1]:,.0f} steps/s", flush=True)
    if a.rounds > 1:
        for t in transports:
            print(f"median of {a.rounds}: RemoteEnv.step (1 env, {t}): "
                  f"{np.median(rates[t]):,.0f} steps/s", flush=True)
    for t in transports:
        for n in [int(x) for x in a.vector.split(",") if x]:
            venv = VectorRemoteEnv(n, client, track="senato", transport=t)
            r = rate(venv, np.tile([0.0, 0.65], (n, 1)), a.seconds)
            print(f"VectorRemoteEnv({n}, {t}).step: {r:,.0f} calls/s = {r * n:,.0f} env-steps/s",
                  flush=True)
            venv.close()


if __name__ == "__main__":
    main()
