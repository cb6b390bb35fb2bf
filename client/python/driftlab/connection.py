"""How a Client reaches the server: the address, TLS and the bearer token.

Each setting is an argument of `driftlab.Client`, else an environment variable (the same names
as driftctl's and the dashboard's; docs/clients.md, "TLS and tokens"):

    argument      variable                   meaning
    target        DRIFTLAB_SERVER            "host:port" (default 127.0.0.1:50051)
    ca            DRIFTLAB_CA                PEM file of the CA to trust; turns TLS on
    tls           DRIFTLAB_TLS=1             TLS with the system's CA roots
    client_cert   DRIFTLAB_CLIENT_CERT       client certificate (PEM file), for mutual TLS
    client_key    DRIFTLAB_CLIENT_KEY        its private key (PEM file)
    server_name   DRIFTLAB_TLS_SERVER_NAME   the name the server's certificate must hold
    token         DRIFTLAB_TOKEN             the bearer token
    token_file    DRIFTLAB_TOKEN_FILE        a file whose first line is the token

The token goes in every call's metadata as "authorization: Bearer TOKEN", added by a client
interceptor, so it works on insecure channels (plain TCP to loopback) as on TLS ones.
"""
from __future__ import annotations

import collections
import os
import stat
import warnings
from typing import List, Optional, Sequence, Tuple, Union

import grpc

DEFAULT_SERVER = "127.0.0.1:50051"
PathLike = Union[str, "os.PathLike[str]"]

_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off", "")


def is_loopback(target: str) -> bool:
    """Whether a gRPC target names this machine: localhost, 127.0.0.0/8, ::1 or a unix socket,
    with or without a dns:/ipv4:/ipv6: scheme and a port."""
    t = target
    if t.startswith(("unix:", "unix-abstract:")):
        return True
    if t.startswith("dns://"):
        t = t[6:].partition("/")[2]
    else:
        for scheme in ("dns:", "ipv4:", "ipv6:"):
            if t.startswith(scheme):
                t = t[len(scheme):]
                break
    t = t.split(",", 1)[0]
    if t.startswith("["):
        host = t[1:].split("]", 1)[0]
    elif t.count(":") == 1:
        host = t.split(":", 1)[0]
    else:
        host = t  # No port, or a bare IPv6 address.
    host = host.lower()
    return host in ("localhost", "::1", "0:0:0:0:0:0:0:1") or host.startswith("127.")


def _read(path: PathLike, what: str, source: str) -> bytes:
    """A file's bytes; an OSError naming the file, what it is and where its path came from."""
    try:
        with open(os.path.expanduser(path), "rb") as f:
            return f.read()
    except OSError as err:
        raise type(err)(err.errno, f"cannot read the {what} ({source}): {err.strerror}",
                        os.fspath(path)) from None


def read_token_file(path: PathLike, source: str = "token_file") -> str:
    """The token in a file: its first line, blanks trimmed. Warns (UserWarning) when the file is
    open to group or others; raises ValueError when the line is empty."""
    token = _read(path, "token file", source).decode("utf-8", "replace").split("\n", 1)[0].strip()
    if not token:
        raise ValueError(f"{source}: the first line of {os.fspath(path)} is empty "
                         "(it holds the token)")
    mode = os.stat(os.path.expanduser(path)).st_mode
    if mode & 0o077:
        warnings.warn(f"driftlab: the token file {os.fspath(path)} is open to group or others "
                      f"(mode {stat.S_IMODE(mode):03o}); chmod 600 {os.fspath(path)}",
                      stacklevel=4)  # The caller of Client().
    return token


class Settings:
    """A resolved connection: target, tls (bool), ca (the CA's path or None: the system's
    roots), root_pem / cert_pem / key_pem (bytes or None), server_name (or None), token (or
    None) and token_source (where the token came from, for messages)."""

    def __init__(self, target: Optional[str] = None, *, ca: Optional[PathLike] = None,
                 token: Optional[str] = None, token_file: Optional[PathLike] = None,
                 client_cert: Optional[PathLike] = None, client_key: Optional[PathLike] = None,
                 tls: Optional[bool] = None, server_name: Optional[str] = None):
        env = os.environ
        self.target: str = target or env.get("DRIFTLAB_SERVER") or DEFAULT_SERVER

        if tls is None:
            word = env.get("DRIFTLAB_TLS", "").strip().lower()
            if word not in _TRUE + _FALSE:
                raise ValueError(f"DRIFTLAB_TLS: {env['DRIFTLAB_TLS']!r} is not 1 or 0")
            tls = word in _TRUE
        self.tls: bool = bool(tls)

        ca_source = "ca" if ca is not None else "DRIFTLAB_CA"
        ca = ca if ca is not None else (env.get("DRIFTLAB_CA") or None)
        self.ca: Optional[str] = os.fspath(ca) if ca is not None else None
        self.root_pem: Optional[bytes] = None
        if ca is not None:
            self.root_pem = _read(ca, "CA file", ca_source)
            if b"-----BEGIN CERTIFICATE-----" not in self.root_pem:
                raise ValueError(f"{ca_source}: {self.ca} holds no PEM certificate "
                                 "(-----BEGIN CERTIFICATE-----)")
            self.tls = True

        cert_source = "client_cert" if client_cert is not None else "DRIFTLAB_CLIENT_CERT"
        key_source = "client_key" if client_key is not None else "DRIFTLAB_CLIENT_KEY"
        client_cert = client_cert if client_cert is not None else (
            env.get("DRIFTLAB_CLIENT_CERT") or None)
        client_key = client_key if client_key is not None else (
            env.get("DRIFTLAB_CLIENT_KEY") or None)
        if (client_cert is None) != (client_key is None):
            raise ValueError(f"{cert_source} needs a client key as well (client_key or "
                             "DRIFTLAB_CLIENT_KEY)" if client_cert is not None else
                             f"{key_source} needs a client certificate as well (client_cert "
                             "or DRIFTLAB_CLIENT_CERT)")
        self.cert_pem: Optional[bytes] = None
        self.key_pem: Optional[bytes] = None
        if client_cert is not None:
            self.cert_pem = _read(client_cert, "client certificate", cert_source)
            self.key_pem = _read(client_key, "client key", key_source)
            self.tls = True

        self.server_name: Optional[str] = server_name or env.get("DRIFTLAB_TLS_SERVER_NAME") or None

        # The token: token=, token_file=, DRIFTLAB_TOKEN, DRIFTLAB_TOKEN_FILE.
        if token is not None and token_file is not None:
            raise ValueError("give token or token_file, not both")
        self.token: Optional[str] = None
        self.token_source = ""
        if token is not None:
            self.token, self.token_source = token.strip(), "token="
        elif token_file is not None:
            self.token = read_token_file(token_file, "token_file")
            self.token_source = f"token_file= {os.fspath(token_file)}"
        elif env.get("DRIFTLAB_TOKEN"):
            self.token, self.token_source = env["DRIFTLAB_TOKEN"].strip(), "DRIFTLAB_TOKEN"
        elif env.get("DRIFTLAB_TOKEN_FILE"):
            path = env["DRIFTLAB_TOKEN_FILE"]
            self.token = read_token_file(path, "DRIFTLAB_TOKEN_FILE")
            self.token_source = f"DRIFTLAB_TOKEN_FILE {path}"
        if self.token is not None:
            if not self.token:
                raise ValueError(f"{self.token_source}: the token is empty")
            if not all(0x20 < ord(ch) < 0x7f for ch in self.token):
                raise ValueError(f"{self.token_source}: the token holds a blank or a "
                                 "non-ASCII character")
            if not self.tls and not is_loopback(self.target):
                warnings.warn(f"driftlab: the token goes to {self.target} in clear text (no TLS);"
                              " give ca= (DRIFTLAB_CA) or tls=True (DRIFTLAB_TLS=1)",
                              stacklevel=3)

    @property
    def metadata(self) -> Tuple[Tuple[str, str], ...]:
        """The metadata every call carries: the authorization header when there is a token."""
        return (("authorization", f"Bearer {self.token}"),) if self.token else ()

    def credentials(self) -> Optional[grpc.ChannelCredentials]:
        """The TLS channel credentials, None for an insecure channel."""
        if not self.tls:
            return None
        return grpc.ssl_channel_credentials(root_certificates=self.root_pem,
                                            private_key=self.key_pem,
                                            certificate_chain=self.cert_pem)

    def options(self, base: Sequence[Tuple[str, object]] = ()) -> List[Tuple[str, object]]:
        """Channel options: `base` and the TLS server-name override."""
        out = list(base)
        if self.tls and self.server_name:
            out.append(("grpc.ssl_target_name_override", self.server_name))
        return out

    def hint(self, code: grpc.StatusCode, message: str) -> str:
        """What to do about a refused token or a failed TLS handshake; "" otherwise."""
        if code == grpc.StatusCode.UNAUTHENTICATED:
            if not self.token:
                return ("no token was sent: set DRIFTLAB_TOKEN or DRIFTLAB_TOKEN_FILE, or give "
                        "Client(token=...) or Client(token_file=...)")
            return (f"the token from {self.token_source} was refused: set DRIFTLAB_TOKEN or "
                    "token_file= to a valid one")
        if code == grpc.StatusCode.PERMISSION_DENIED:
            return ((f"the token from {self.token_source}" if self.token else "the caller") +
                    " lacks the scope for this call (read < run < admin): use a token with a "
                    "wider scope")
        if code != grpc.StatusCode.UNAVAILABLE:
            return ""
        lower = message.lower()
        tls_failure = any(w in lower for w in ("ssl", "handshake", "certificate", "tls"))
        # A TLS server that wants a client certificate closes the connection without a word.
        if self.tls and self.cert_pem is None and "socket closed" in lower:
            return ("the server closed the connection during TLS: if it wants a client "
                    "certificate (mutual TLS), give client_cert= and client_key= "
                    "(DRIFTLAB_CLIENT_CERT, DRIFTLAB_CLIENT_KEY)")
        if self.tls and tls_failure:
            by = (f"the CA in {self.ca}" if self.ca else
                  "a CA of the system's roots (ca= or DRIFTLAB_CA names one)")
            name = f"'{self.server_name}'" if self.server_name else f"the host of {self.target}"
            return (f"TLS failed: the server's certificate must be signed by {by} and name "
                    f"{name} (server_name= or DRIFTLAB_TLS_SERVER_NAME overrides the name)")
        if not self.tls and "refused" not in lower:
            return "if the server uses TLS, give ca= (DRIFTLAB_CA) or tls=True (DRIFTLAB_TLS=1)"
        return ""


class _CallDetails(collections.namedtuple(
        "_CallDetails", ("method", "timeout", "metadata", "credentials", "wait_for_ready",
                         "compression")), grpc.ClientCallDetails):
    pass


class MetadataInterceptor(grpc.UnaryUnaryClientInterceptor, grpc.UnaryStreamClientInterceptor,
                          grpc.StreamUnaryClientInterceptor, grpc.StreamStreamClientInterceptor):
    """Adds fixed metadata (the authorization header) to every call of a channel."""

    def __init__(self, metadata: Sequence[Tuple[str, str]]):
        self._metadata = tuple(metadata)

    def _details(self, d):
        return _CallDetails(d.method, d.timeout, tuple(d.metadata or ()) + self._metadata,
                            d.credentials, getattr(d, "wait_for_ready", None),
                            getattr(d, "compression", None))

    def intercept_unary_unary(self, continuation, client_call_details, request):
        return continuation(self._details(client_call_details), request)

    def intercept_unary_stream(self, continuation, client_call_details, request):
        return continuation(self._details(client_call_details), request)

    def intercept_stream_unary(self, continuation, client_call_details, request_iterator):
        return continuation(self._details(client_call_details), request_iterator)

    def intercept_stream_stream(self, continuation, client_call_details, request_iterator):
        return continuation(self._details(client_call_details), request_iterator)


def add_arguments(parser) -> None:
    """Adds the connection flags to an argparse parser (the examples' and tools'): --server,
    --ca, --tls, --token-file, --client-cert, --client-key, --tls-server-name. Unset flags
    leave the environment variables' values; there is no --token (argv shows in ps)."""
    g = parser.add_argument_group("connection (each flag overrides its DRIFTLAB_* variable)")
    g.add_argument("--server", default=None,
                   help="host:port (default $DRIFTLAB_SERVER or 127.0.0.1:50051)")
    g.add_argument("--ca", default=None, help="PEM file of the CA to trust; turns TLS on "
                   "($DRIFTLAB_CA)")
    g.add_argument("--tls", action="store_true", default=None,
                   help="TLS with the system's CA roots ($DRIFTLAB_TLS=1)")
    g.add_argument("--token-file", default=None,
                   help="file whose first line is the bearer token ($DRIFTLAB_TOKEN_FILE; or "
                   "the token itself in $DRIFTLAB_TOKEN)")
    g.add_argument("--client-cert", default=None, help="client certificate for mutual TLS "
                   "($DRIFTLAB_CLIENT_CERT)")
    g.add_argument("--client-key", default=None, help="its private key ($DRIFTLAB_CLIENT_KEY)")
    g.add_argument("--tls-server-name", default=None, help="the name the server's "
                   "certificate must hold ($DRIFTLAB_TLS_SERVER_NAME)")


def client_arguments(args) -> dict:
    """The Client keyword arguments from flags added by add_arguments."""
    return dict(target=args.server, ca=args.ca, tls=args.tls, token_file=args.token_file,
                client_cert=args.client_cert, client_key=args.client_key,
                server_name=args.tls_server_name)
