"""TLS and bearer tokens from the clients' side (docs/clients.md, "TLS and tokens"): the Python
Client, driftctl and the dashboard bridge against `driftlabd serve` with --tls-cert/--tls-key,
--auth-tokens and, for mutual TLS, --tls-client-ca; all on 127.0.0.1, with throwaway
certificates from tests/tls/make_test_certs.sh."""
import json
import os
import re
import secrets
import shutil
import subprocess
import types
import urllib.error
import urllib.request
import warnings

import pytest

from conftest import BIN_DIR, ROOT, Server

DRIFTCTL = os.path.join(BIN_DIR, "driftctl")
DASHBOARD = os.path.join(ROOT, "client", "dashboard")
CONNECTION_VARIABLES = ("DRIFTLAB_SERVER", "DRIFTLAB_CA", "DRIFTLAB_TLS", "DRIFTLAB_TOKEN",
                        "DRIFTLAB_TOKEN_FILE", "DRIFTLAB_CLIENT_CERT", "DRIFTLAB_CLIENT_KEY",
                        "DRIFTLAB_TLS_SERVER_NAME")


@pytest.fixture(autouse=True)
def no_connection_variables(monkeypatch):
    """Each test starts without the connection variables of whoever runs the suite."""
    for name in CONNECTION_VARIABLES:
        monkeypatch.delenv(name, raising=False)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    """Certificates (ca, server, client, other_ca), a token per scope (read, run, admin), each
    also in a 0600 token file, and the server's token table."""
    d = tmp_path_factory.mktemp("tls")
    subprocess.run([os.path.join(ROOT, "tests", "tls", "make_test_certs.sh"), str(d)], check=True,
                   timeout=60)
    p = types.SimpleNamespace(ca=str(d / "ca.crt"), other_ca=str(d / "other-ca.crt"),
                              server=str(d / "server.crt"), server_key=str(d / "server.key"),
                              client=str(d / "client.crt"), client_key=str(d / "client.key"))
    p.token, p.token_file = {}, {}
    table = []
    for name, scope in (("reader", "read"), ("runner", "run"), ("boss", "admin")):
        p.token[scope] = f"{scope}-{secrets.token_hex(16)}"
        table.append(f"{name} {p.token[scope]} {scope}")
        path = d / f"{scope}.token"
        path.write_text(p.token[scope] + "\n")
        path.chmod(0o600)
        p.token_file[scope] = str(path)
    p.tokens = str(d / "tokens")
    with open(p.tokens, "w") as f:
        f.write("# name token scope\n" + "\n".join(table) + "\n")
    os.chmod(p.tokens, 0o600)
    return p


def start(tmp_path_factory, name, *args):
    return Server(str(tmp_path_factory.mktemp(name)), args, name=name)


@pytest.fixture(scope="module")
def tls_server(pki, tmp_path_factory):
    """TLS and tokens."""
    s = start(tmp_path_factory, "tls", "--tls-cert", pki.server, "--tls-key", pki.server_key,
              "--auth-tokens", pki.tokens)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def mtls_server(pki, tmp_path_factory):
    """Mutual TLS (a client certificate signed by the test CA) and tokens."""
    s = start(tmp_path_factory, "mtls", "--tls-cert", pki.server, "--tls-key", pki.server_key,
              "--tls-client-ca", pki.ca, "--auth-tokens", pki.tokens)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def token_server(pki, tmp_path_factory):
    """Tokens over plain TCP on loopback."""
    s = start(tmp_path_factory, "plain", "--auth-tokens", pki.tokens)
    yield s
    s.stop()


def client(target, **kwargs):
    from driftlab import Client
    return Client(target, timeout_s=20, **kwargs)


# ----- the Python client --------------------------------------------------------------------

def test_read_token_lists_tracks_over_tls(tls_server, pki):
    with client(tls_server.target, ca=pki.ca, token=pki.token["read"]) as c:
        assert c.tls
        assert "tracks/senato" in [t.name for t in c.list_tracks()]
        info = c.server_info()
        assert (info.principal, info.scope, info.tls, info.tokens) == ("reader", "read", True, True)


def test_read_token_cannot_create_a_job(tls_server, pki):
    from driftlab import PermissionDenied
    import grpc
    with client(tls_server.target, ca=pki.ca, token=pki.token["read"]) as c:
        with pytest.raises(PermissionDenied) as e:
            c.submit_plan(track="straight", ds_m=2.0)
    assert e.value.code == grpc.StatusCode.PERMISSION_DENIED
    assert "run scope" in e.value.message and "reader" in e.value.message
    assert "wider scope" in e.value.hint and "wider scope" in str(e.value)


def test_missing_or_unknown_token_is_unauthenticated(tls_server, pki):
    from driftlab import Unauthenticated
    with client(tls_server.target, ca=pki.ca) as c:
        with pytest.raises(Unauthenticated) as e:
            c.list_tracks()
    assert "no token was sent" in e.value.hint and "DRIFTLAB_TOKEN" in str(e.value)
    with client(tls_server.target, ca=pki.ca, token="unknown-" + "x" * 20) as c:
        with pytest.raises(Unauthenticated) as e:
            c.list_tracks()
    assert "token= was refused" in str(e.value)
    assert "unknown-" not in str(e.value)  # The token itself is not repeated.


def test_job_and_session_record_the_principal_over_every_transport(tls_server, pki):
    from driftlab import RemoteEnv
    with client(tls_server.target, ca=pki.ca, token=pki.token["run"]) as c:
        job = c.wait(c.submit_plan(track="straight", ds_m=2.0), timeout_s=60)
        assert job.principal == "runner"
        assert job.name in [j.name for j in c.list_jobs() if j.principal == "runner"]
        # The stream transport drives grpc-core itself, below the channel's interceptor: its
        # initial metadata must carry the token too.
        for transport in ("stream", "unary", "stream-sync"):
            env = RemoteEnv(c, track="straight", transport=transport)
            try:
                assert c.get_session(env.session_name).principal == "runner"
                env.reset(seed=1)
                obs, *_ = env.step([0.0, 0.7])
                assert obs.shape == (38,), transport
            finally:
                env.close()
    with client(tls_server.target, ca=pki.ca, token=pki.token["admin"]) as admin:
        assert admin.get_job(job).principal == "runner"


def test_settings_from_environment_variables(tls_server, pki, monkeypatch):
    from driftlab import Client
    monkeypatch.setenv("DRIFTLAB_SERVER", tls_server.target)
    monkeypatch.setenv("DRIFTLAB_CA", pki.ca)
    monkeypatch.setenv("DRIFTLAB_TOKEN_FILE", pki.token_file["read"])
    with Client() as c:
        assert c.server_info().principal == "reader"
    # DRIFTLAB_TOKEN before DRIFTLAB_TOKEN_FILE; an argument before both.
    monkeypatch.setenv("DRIFTLAB_TOKEN", pki.token["run"])
    with Client() as c:
        assert c.server_info().principal == "runner"
    with Client(token_file=pki.token_file["admin"]) as c:
        assert c.server_info().principal == "boss"


def test_wrong_ca_fails_with_a_clear_error(tls_server, pki):
    from driftlab import Unavailable
    with client(tls_server.target, ca=pki.other_ca, token=pki.token["read"]) as c:
        with pytest.raises(Unavailable) as e:
            c.list_tracks()
    text = str(e.value)
    assert "certificate verify failed" in text.lower(), text
    assert "TLS failed" in text and pki.other_ca in text, text


def test_missing_ca_file_is_named():
    from driftlab import Client
    missing = "/nonexistent/driftlab-ca.crt"
    with pytest.raises(FileNotFoundError) as e:
        Client("127.0.0.1:1", ca=missing)
    assert missing in str(e.value) and "CA file" in str(e.value)


def test_plain_client_to_a_tls_server_is_told_about_tls(tls_server, pki):
    from driftlab import Unavailable
    with client(tls_server.target, token=pki.token["read"]) as c:
        with pytest.raises(Unavailable) as e:
            c.list_tracks()
    assert "if the server uses TLS" in str(e.value)


def test_server_name_override(tls_server, pki):
    from driftlab import Unavailable
    # The certificate names localhost, 127.0.0.1 and ::1.
    with client(tls_server.target, ca=pki.ca, token=pki.token["read"],
                server_name="localhost") as c:
        assert c.list_tracks(limit=1)
    with client(tls_server.target, ca=pki.ca, token=pki.token["read"],
                server_name="wrong.example") as c:
        with pytest.raises(Unavailable) as e:
            c.list_tracks(limit=1)
    assert "wrong.example" in str(e.value)


def test_mutual_tls_with_and_without_a_client_certificate(mtls_server, pki):
    from driftlab import Unavailable
    with client(mtls_server.target, ca=pki.ca, token=pki.token["read"],
                client_cert=pki.client, client_key=pki.client_key) as c:
        assert c.server_info().principal == "reader"
    with client(mtls_server.target, ca=pki.ca, token=pki.token["read"]) as c:
        with pytest.raises(Unavailable) as e:
            c.list_tracks(limit=1)
    assert "client certificate" in str(e.value)


def test_token_over_plain_tcp_to_loopback(token_server, pki):
    from driftlab import RemoteEnv, Unauthenticated
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # Loopback: no clear-text warning.
        c = client(token_server.target, token=pki.token["run"])
    with c:
        assert not c.tls and c.server_info().principal == "runner"
        env = RemoteEnv(c, track="straight")  # The core stream, with the token's metadata.
        try:
            env.reset(seed=1)
            env.step([0.0, 0.7])
        finally:
            env.close()
    with client(token_server.target) as c:
        with pytest.raises(Unauthenticated):
            c.list_tracks(limit=1)


def test_token_file_open_to_others_warns(pki, tmp_path):
    from driftlab import Client
    path = tmp_path / "token"
    path.write_text("  " + pki.token["read"] + "  \nignored\n")
    path.chmod(0o644)
    with pytest.warns(UserWarning, match="chmod 600"):
        c = Client("127.0.0.1:1", token_file=str(path))
    assert c.call_metadata == (("authorization", "Bearer " + pki.token["read"]),)
    c.close()


def test_clear_text_warning_and_bad_settings(pki):
    from driftlab import Client
    # No call is made: a channel connects on its first call.
    with pytest.warns(UserWarning, match="in clear text"):
        Client("192.0.2.1:50051", token=pki.token["read"]).close()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Client("192.0.2.1:50051", token=pki.token["read"], ca=pki.ca).close()
    with pytest.raises(ValueError, match="blank or a non-ASCII"):
        Client("127.0.0.1:1", token="two words")
    with pytest.raises(ValueError, match="not both"):
        Client("127.0.0.1:1", token="a", token_file=pki.token_file["read"])
    with pytest.raises(ValueError, match="client key"):
        Client("127.0.0.1:1", ca=pki.ca, client_cert=pki.client)
    with pytest.raises(ValueError, match="no PEM certificate"):
        Client("127.0.0.1:1", ca=pki.token_file["read"])


# ----- driftctl -----------------------------------------------------------------------------

def ctl(*args, env=None):
    full_env = {k: v for k, v in os.environ.items() if k not in CONNECTION_VARIABLES}
    full_env.update(env or {})
    return subprocess.run([DRIFTCTL, *args], capture_output=True, text=True, env=full_env,
                          timeout=60)


def test_driftctl_with_environment_variables(tls_server, pki):
    env = {"DRIFTLAB_SERVER": tls_server.target, "DRIFTLAB_CA": pki.ca,
           "DRIFTLAB_TOKEN": pki.token["read"]}
    r = ctl("tracks", env=env)
    assert r.returncode == 0 and "tracks/senato" in r.stdout, r.stderr
    r = ctl("--json", "info", env=dict(env, DRIFTLAB_TOKEN="",
                                       DRIFTLAB_TOKEN_FILE=pki.token_file["run"]))
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert (info["principal"], info["scope"], info["tls"]) == ("runner", "run", True)
    r = ctl("info", env=dict(env, DRIFTLAB_TLS_SERVER_NAME="wrong.example"))
    assert r.returncode == 4 and "wrong.example" in r.stderr, r.stderr


def test_driftctl_flags_before_and_after_the_command(tls_server, pki):
    conn = ["--ca", pki.ca, "--token-file", pki.token_file["read"]]
    for args in ([*conn, "tracks"], ["tracks", *conn], ["--server", tls_server.target,
                 f"--ca={pki.ca}", "tracks", f"--token-file={pki.token_file['read']}"]):
        r = ctl(*args, env={"DRIFTLAB_SERVER": tls_server.target})
        assert r.returncode == 0 and "tracks/senato" in r.stdout, (args, r.stderr)
    # A flag over its variable.
    r = ctl("tracks", "--ca", pki.ca, env={"DRIFTLAB_SERVER": tls_server.target,
                                             "DRIFTLAB_CA": pki.other_ca,
                                             "DRIFTLAB_TOKEN": pki.token["read"]})
    assert r.returncode == 0, r.stderr
    r = ctl("tracks", "--tls-server-name", "localhost", *conn,
            env={"DRIFTLAB_SERVER": tls_server.target})
    assert r.returncode == 0, r.stderr


def test_driftctl_refusals_say_what_to_do(tls_server, pki):
    env = {"DRIFTLAB_SERVER": tls_server.target, "DRIFTLAB_CA": pki.ca}
    r = ctl("tracks", env=env)
    assert r.returncode == 1, r.stderr
    assert "unauthenticated:" in r.stderr and "no token was sent" in r.stderr
    assert "DRIFTLAB_TOKEN" in r.stderr and "--token-file" in r.stderr
    r = ctl("plan", "--track", "straight", "--ds", "2", "--token-file", pki.token_file["read"],
            env=env)
    assert r.returncode == 1, r.stderr
    assert "permission denied:" in r.stderr and "run scope" in r.stderr
    assert "wider scope" in r.stderr and pki.token_file["read"] in r.stderr
    assert pki.token["read"] not in r.stderr
    r = ctl("tracks", env=dict(env, DRIFTLAB_CA=pki.other_ca, DRIFTLAB_TOKEN=pki.token["read"]))
    assert r.returncode == 4, r.stderr
    assert "TLS failed" in r.stderr and pki.other_ca in r.stderr
    assert "Handshake failed with fatal error" not in r.stderr  # gRPC's own log line.
    r = ctl("tracks", env={"DRIFTLAB_SERVER": tls_server.target,
                           "DRIFTLAB_TOKEN": pki.token["read"]})
    assert r.returncode == 4 and "if the server uses TLS" in r.stderr, r.stderr
    # Local mistakes: exit 2, naming the file or the flag.
    r = ctl("tracks", "--ca", "/nonexistent/ca.crt", env=env)
    assert r.returncode == 2, r.stderr
    assert "--ca: cannot read /nonexistent/ca.crt: No such file or directory" in r.stderr
    r = ctl("tracks", env=dict(env, DRIFTLAB_TOKEN_FILE="/nonexistent/token"))
    assert r.returncode == 2 and "DRIFTLAB_TOKEN_FILE: cannot read /nonexistent/token" in r.stderr
    r = ctl("tracks", "--token", pki.token["read"], env=env)
    assert r.returncode == 2 and "no --token flag" in r.stderr and "ps" in r.stderr
    r = ctl("--help")
    assert r.returncode == 0 and "--token-file FILE" in r.stdout
    assert "no --token flag" in r.stdout and "DRIFTLAB_CA" in r.stdout


def test_driftctl_mutual_tls(mtls_server, pki):
    env = {"DRIFTLAB_SERVER": mtls_server.target, "DRIFTLAB_CA": pki.ca,
           "DRIFTLAB_TOKEN": pki.token["read"]}
    r = ctl("tracks", "--client-cert", pki.client, "--client-key", pki.client_key, env=env)
    assert r.returncode == 0, r.stderr
    r = ctl("tracks", env=dict(env, DRIFTLAB_CLIENT_CERT=pki.client,
                               DRIFTLAB_CLIENT_KEY=pki.client_key))
    assert r.returncode == 0, r.stderr
    r = ctl("tracks", env=env)
    assert r.returncode == 4 and "client certificate" in r.stderr, r.stderr
    r = ctl("tracks", "--client-cert", pki.client, env=env)
    assert r.returncode == 2 and "--client-cert needs a key" in r.stderr, r.stderr


def test_driftctl_shows_the_principal(tls_server, pki):
    env = {"DRIFTLAB_SERVER": tls_server.target, "DRIFTLAB_CA": pki.ca,
           "DRIFTLAB_TOKEN": pki.token["run"]}
    r = ctl("plan", "--track", "straight", "--ds", "2", env=env)
    assert r.returncode == 0, r.stderr
    assert re.search(r"^principal\s+runner$", r.stdout, re.M), r.stdout
    name = re.search(r"^name\s+(jobs/\d+)$", r.stdout, re.M).group(1)
    r = ctl("jobs", "list", env=env)
    assert r.returncode == 0, r.stderr
    row = [line.split() for line in r.stdout.splitlines() if line.split()[0] == name][0]
    assert row[6] == "runner", row  # name kind state % created run principal ...
    r = ctl("sim", "--track", "straight", env=env)  # A session, stepped over the stream.
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.splitlines()[0])["principal"] == "runner"


def test_driftctl_token_over_plain_tcp(token_server, pki):
    r = ctl("tracks", env={"DRIFTLAB_SERVER": token_server.target,
                           "DRIFTLAB_TOKEN": pki.token["read"]})
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr
    # To another host the token would go in clear: a warning. (A usage error ends the command
    # before any call, so nothing is sent there.)
    r = ctl("--server", "192.0.2.1:50051", "jobs", "show",
            env={"DRIFTLAB_TOKEN": pki.token["read"]})
    assert r.returncode == 2, r.stderr
    assert "warning: the token goes to 192.0.2.1:50051 in clear text" in r.stderr


# ----- the dashboard bridge -----------------------------------------------------------------

NODE = shutil.which("node")
needs_bridge = pytest.mark.skipif(
    NODE is None or not os.path.isdir(os.path.join(DASHBOARD, "node_modules", "@grpc")),
    reason="node or the dashboard's npm packages (npm ci in client/dashboard) are missing")


class Bridge:
    """node server.js on 127.0.0.1:0 with the given flags and variables."""

    def __init__(self, args, env):
        full_env = {k: v for k, v in os.environ.items() if k not in CONNECTION_VARIABLES}
        full_env.update(env)
        self.proc = subprocess.Popen([NODE, os.path.join(DASHBOARD, "server.js"), "--listen",
                                      "127.0.0.1:0", *args], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, env=full_env)
        self.banner = self.proc.stdout.readline()
        m = re.search(r"http://(127\.0\.0\.1:\d+)/", self.banner)
        if m is None:
            self.proc.wait(timeout=10)
            self.stderr = self.proc.stderr.read()
            self.url = None
        else:
            self.url = f"http://{m.group(1)}"

    def request(self, path, body=None):
        """(HTTP status, response text)."""
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data,
                                     method="GET" if body is None else "POST")
        try:
            with urllib.request.urlopen(req, timeout=30) as r:
                return r.status, r.read().decode()
        except urllib.error.HTTPError as e:
            return e.code, e.read().decode()

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=10)


@needs_bridge
def test_dashboard_bridge_with_tls_and_tokens(tls_server, pki):
    tokens = list(pki.token.values())
    run = Bridge(["--grpc", tls_server.target, "--ca", pki.ca, "--token-file",
                  pki.token_file["run"]], {})
    read = Bridge(["--grpc", tls_server.target],
                  {"DRIFTLAB_CA": pki.ca, "DRIFTLAB_TOKEN": pki.token["read"]})
    none = Bridge(["--grpc", tls_server.target, "--ca", pki.ca], {})
    try:
        for b in (run, read, none):
            assert b.url, b.banner + getattr(b, "stderr", "")
        seen = run.banner + read.banner
        status, text = run.request("/api/tracks")
        assert status == 200 and "tracks/senato" in text, text
        seen += text
        status, text = run.request("/api/jobs", {"spec": {"plan": {
            "track": {"track": "tracks/straight"}, "ds_m": 2}}})
        assert status == 200, text
        job = json.loads(text)
        assert job["principal"] == "runner"
        seen += text
        # WatchJob is a stream: it carries the token as well.
        status, text = run.request(f"/api/{job['name']}/watch")
        assert status == 200 and "event: job" in text and "event: end" in text, text
        assert "event: failure" not in text, text
        seen += text
        status, text = read.request("/api/jobs", {"spec": {"plan": {
            "track": {"track": "tracks/straight"}}}})
        assert status == 403, text
        body = json.loads(text)
        assert body["code"] == 7 and "run scope" in body["error"] and "scope" in body["hint"]
        seen += text
        status, text = none.request("/api/tracks")
        assert status == 401, text
        assert "DRIFTLAB_TOKEN" in json.loads(text)["hint"]
        seen += text
        assert not any(t in seen for t in tokens), "a token reached the browser's side"
    finally:
        for b in (run, read, none):
            b.stop()
    # Local mistakes: exit 2 naming the file.
    bad = Bridge(["--grpc", tls_server.target, "--ca", "/nonexistent/ca.crt"], {})
    assert bad.url is None and bad.proc.returncode == 2
    assert "--ca: cannot read the CA file /nonexistent/ca.crt" in bad.stderr
    bad = Bridge(["--grpc", tls_server.target, "--token", "x"], {})
    assert bad.url is None and "no --token flag" in bad.stderr


@needs_bridge
def test_dashboard_bridge_mutual_tls(mtls_server, pki):
    b = Bridge(["--grpc", mtls_server.target, "--client-cert", pki.client, "--client-key",
                pki.client_key, "--tls-server-name", "localhost"],
               {"DRIFTLAB_CA": pki.ca, "DRIFTLAB_TOKEN_FILE": pki.token_file["read"]})
    try:
        assert b.url, b.banner + getattr(b, "stderr", "")
        status, text = b.request("/api/info")
        assert status == 200 and json.loads(text)["principal"] == "reader", text
    finally:
        b.stop()
    b = Bridge(["--grpc", mtls_server.target, "--ca", pki.ca],
               {"DRIFTLAB_TOKEN": pki.token["read"]})
    try:
        status, text = b.request("/api/info")
        assert status == 503, text
    finally:
        b.stop()
