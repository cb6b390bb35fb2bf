#!/usr/bin/python3
"""driftlab health check: one grpc.health.v1.Health/Check call, exit 0 when the answer is SERVING.

Installed as /usr/lib/driftlab/healthcheck (the container's HEALTHCHECK and the Kubernetes exec
probes). Debian's python3-grpcio has no grpc_health module, so the two messages are encoded by
hand: HealthCheckRequest { string service = 1; } and HealthCheckResponse { ServingStatus status = 1; }
with SERVING = 1.

usage: healthcheck [--server HOST:PORT] [--service NAME] [--timeout S]
                   [--ca FILE [--server-name NAME] [--cert FILE --key FILE]]

  --server       default $DRIFTLAB_SERVER or 127.0.0.1:50051
  --service      the service to ask about; default "" (the whole server)
  --ca           TLS: the CA that signed the server's certificate (default $DRIFTLAB_CA); without
                 it the check speaks plaintext
  --server-name  TLS: the name to check the certificate against when it differs from HOST
                 (default $DRIFTLAB_TLS_SERVER_NAME)
  --cert, --key  TLS: a client certificate and its key, for a server with --tls-client-ca
                 (default $DRIFTLAB_CLIENT_CERT, $DRIFTLAB_CLIENT_KEY)
  A token in $DRIFTLAB_TOKEN (or the first line of $DRIFTLAB_TOKEN_FILE) is sent as
  `authorization: Bearer TOKEN`; driftlabd's health service is open, so it is not needed there.
  The variables are the clients' (docs/clients.md).

Exit status: 0 SERVING, 1 any other status or an RPC error, 2 a usage error.
"""
import argparse
import os
import sys

SERVING = 1
_STATUS_NAMES = {0: "UNKNOWN", 1: "SERVING", 2: "NOT_SERVING", 3: "SERVICE_UNKNOWN"}


def _varint(n):
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def encode_request(service):
    """HealthCheckRequest{service}: field 1, wire type 2 (length-delimited); empty encodes as b""."""
    data = service.encode("utf-8")
    return b"\x0a" + _varint(len(data)) + data if data else b""


def decode_status(data):
    """The status (field 1, varint) of a HealthCheckResponse; 0 (UNKNOWN) when absent."""
    i, status = 0, 0
    while i < len(data):
        key, i = _read_varint(data, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _read_varint(data, i)
            if field == 1:
                status = value
        elif wire == 2:
            length, i = _read_varint(data, i)
            i += length
        elif wire == 1:
            i += 8
        elif wire == 5:
            i += 4
        else:
            raise ValueError("unsupported wire type %d" % wire)
    if i != len(data):
        raise ValueError("truncated HealthCheckResponse")
    return status


def _read_varint(data, i):
    shift, value = 0, 0
    while True:
        if i >= len(data) or shift > 63:
            raise ValueError("truncated varint")
        b = data[i]
        i += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, i
        shift += 7


def _read(path):
    with open(path, "rb") as f:
        return f.read()


def main(argv):
    p = argparse.ArgumentParser(prog="healthcheck", add_help=False)
    p.add_argument("-h", "--help", action="store_true")
    p.add_argument("--server", default=os.environ.get("DRIFTLAB_SERVER") or "127.0.0.1:50051")
    p.add_argument("--service", default="")
    p.add_argument("--timeout", type=float, default=5.0)
    p.add_argument("--ca", default=os.environ.get("DRIFTLAB_CA") or "")
    p.add_argument("--server-name", default=os.environ.get("DRIFTLAB_TLS_SERVER_NAME") or "")
    p.add_argument("--cert", default=os.environ.get("DRIFTLAB_CLIENT_CERT") or "")
    p.add_argument("--key", default=os.environ.get("DRIFTLAB_CLIENT_KEY") or "")
    try:
        args = p.parse_args(argv)
    except SystemExit as e:
        return 2
    if args.help:
        print(__doc__.strip())
        return 0
    if bool(args.cert) != bool(args.key):
        print("healthcheck: --cert and --key go together", file=sys.stderr)
        return 2
    if args.cert and not args.ca:
        print("healthcheck: --cert needs --ca (a client certificate is only sent over TLS)",
              file=sys.stderr)
        return 2

    try:
        import grpc  # Debian's python3-grpcio; imported late so that --help works without it
    except ImportError:
        print("healthcheck: no grpc module (install python3-grpcio)", file=sys.stderr)
        return 2

    options = [("grpc.enable_retries", 0)]
    try:
        if args.ca:
            creds = grpc.ssl_channel_credentials(
                root_certificates=_read(args.ca),
                private_key=_read(args.key) if args.key else None,
                certificate_chain=_read(args.cert) if args.cert else None)
            if args.server_name:
                options.append(("grpc.ssl_target_name_override", args.server_name))
            channel = grpc.secure_channel(args.server, creds, options=options)
        else:
            channel = grpc.insecure_channel(args.server, options=options)
    except OSError as e:
        print("healthcheck: %s" % e, file=sys.stderr)
        return 2
    metadata = []
    token = os.environ.get("DRIFTLAB_TOKEN", "")
    if not token and os.environ.get("DRIFTLAB_TOKEN_FILE"):
        try:
            token = _read(os.environ["DRIFTLAB_TOKEN_FILE"]).decode("utf-8").splitlines()[0].strip()
        except (OSError, UnicodeDecodeError, IndexError) as e:
            print("healthcheck: DRIFTLAB_TOKEN_FILE: %s" % e, file=sys.stderr)
            return 2
    if token:
        metadata.append(("authorization", "Bearer " + token))
    check = channel.unary_unary("/grpc.health.v1.Health/Check",
                                request_serializer=None, response_deserializer=None)
    try:
        reply = check(encode_request(args.service), timeout=args.timeout, metadata=metadata)
        status = decode_status(reply)
    except grpc.RpcError as e:
        print("healthcheck: %s: %s: %s" % (args.server, e.code().name, e.details()),
              file=sys.stderr)
        return 1
    except ValueError as e:
        print("healthcheck: %s: bad reply: %s" % (args.server, e), file=sys.stderr)
        return 1
    finally:
        channel.close()
    name = _STATUS_NAMES.get(status, str(status))
    what = args.service or "server"
    if status != SERVING:
        print("healthcheck: %s %s: %s" % (args.server, what, name), file=sys.stderr)
        return 1
    print("%s %s: %s" % (args.server, what, name))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
