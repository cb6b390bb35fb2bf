#!/usr/bin/python3
"""Checks deploy/Containerfile and deploy/k8s/*.yaml for the rules that matter to this project.

Debian packages no Containerfile linter (hadolint is not in Debian) and no Kubernetes schema
checker (kubeconform, kubeval are not either); yamllint, run beside this script, checks the YAML
itself. This script checks what those tools would not know anyway:

Containerfile: a pinned base (Debian bookworm-slim, never `latest`), no ADD (so no ADD of a URL),
COPY of exactly the file CPack writes, apt-get install with --no-install-recommends and the lists
removed in the same RUN, a final USER that is numeric and not 0 (runAsNonRoot can check it), the
UID the manifests run as, VOLUME /var/lib/driftlab, EXPOSE 50051, a HEALTHCHECK through the
packaged gRPC health check, exec-form ENTRYPOINT/CMD/HEALTHCHECK, STOPSIGNAL SIGTERM.

Manifests: every object has apiVersion, kind and metadata.name; the StatefulSet has replicas: 1,
a headless governing Service, a selector matching its pod labels, a volumeClaimTemplate mounted
at /var/lib/driftlab (ReadWriteOnce), pod and container securityContext (runAsNonRoot, a
non-zero runAsUser, no privilege escalation, read-only root file system, all capabilities
dropped, RuntimeDefault seccomp), requests and limits for CPU and memory, startup, readiness and
liveness probes through the gRPC health service, Secrets mounted read-only and the files its
arguments name under those mounts, terminationGracePeriodSeconds above --grace, a non-loopback
--listen only with TLS and tokens; the Service selects the pods and targets port 50051; the
kustomization lists every manifest.

usage: check_deploy_files.py DEPLOY_DIR
Prints each problem as FILE: problem and exits 1 when there is one.
"""
import glob
import json
import os
import re
import sys

import yaml

problems = []


def problem(where, what):
    problems.append("%s: %s" % (where, what))


# ---------------------------------------------------------------------------------------------
# Containerfile
# ---------------------------------------------------------------------------------------------
def containerfile_instructions(path):
    """[(line number, INSTRUCTION, arguments)] with continuation lines joined, comments dropped."""
    out, buf, start = [], "", 0
    with open(path) as f:
        for n, raw in enumerate(f, 1):
            line = raw.rstrip("\n")
            if not buf and (not line.strip() or line.lstrip().startswith("#")):
                continue
            if buf and line.lstrip().startswith("#"):
                continue
            if not buf:
                start = n
            if line.endswith("\\"):
                buf += line[:-1] + " "
                continue
            buf += line
            word, _, rest = buf.strip().partition(" ")
            out.append((start, word.upper(), rest.strip()))
            buf = ""
    return out


def check_containerfile(path, k8s_uid, deb_glob):
    name = os.path.basename(path)
    ins = containerfile_instructions(path)
    args = {}
    kinds = [i[1] for i in ins]

    for n, word, rest in ins:
        where = "%s:%d" % (name, n)
        if word == "ARG":
            key, _, value = rest.partition("=")
            args[key.strip()] = value.strip().strip('"')
        elif word == "FROM":
            image = re.sub(r"\$\{?(\w+)\}?", lambda m: args.get(m.group(1), m.group(0)),
                           rest.split()[0])
            if "$" in image:
                problem(where, "FROM %s: an ARG without a default" % rest)
                continue
            repo, _, digest = image.partition("@")
            tag = repo.rsplit(":", 1)[1] if ":" in repo.rsplit("/", 1)[-1] else ""
            if not digest and not tag:
                problem(where, "FROM %s has no tag or digest (it would be latest)" % image)
            if tag == "latest":
                problem(where, "FROM %s: latest is not a pinned base" % image)
            if not re.match(r"^(docker\.io/)?(library/)?debian:bookworm(-\d{8})?-slim$", repo):
                problem(where, "FROM %s: the package is built for Debian bookworm-slim" % image)
        elif word == "ADD":
            problem(where, "ADD (use COPY; ADD fetches URLs and unpacks archives)")
        elif word == "COPY":
            parts = rest.split()
            srcs = [p for p in parts[:-1] if not p.startswith("--")]
            if srcs != [deb_glob]:
                problem(where, "COPY %s: the image takes only the package (%s)" % (rest, deb_glob))
        elif word == "RUN":
            if re.search(r"\b(curl|wget)\b", rest):
                problem(where, "RUN downloads with curl/wget: install from Debian's archive")
            if re.search(r"\bsudo\b", rest):
                problem(where, "RUN uses sudo")
            if re.search(r"\bapt-get\s+(-\S+\s+)*install\b", rest):
                if "--no-install-recommends" not in rest:
                    problem(where, "apt-get install without --no-install-recommends")
                if not re.search(r"\bapt-get\s+(-\S+\s+)*update\b", rest):
                    problem(where, "apt-get install without apt-get update in the same RUN")
                if "rm -rf /var/lib/apt/lists" not in rest:
                    problem(where, "apt-get install leaves /var/lib/apt/lists in the layer")
            if "apt-get upgrade" in rest or "dist-upgrade" in rest:
                problem(where, "apt-get upgrade in the image: rebuild on a newer base instead")
        elif word in ("ENTRYPOINT", "CMD", "HEALTHCHECK"):
            form = rest
            if word == "HEALTHCHECK":
                if rest.strip().upper() == "NONE":
                    problem(where, "HEALTHCHECK NONE")
                    continue
                m = re.search(r"\bCMD\s+(.*)$", rest)
                if not m:
                    problem(where, "HEALTHCHECK without CMD")
                    continue
                form = m.group(1)
            try:
                argv = json.loads(form)
            except ValueError:
                problem(where, "%s in shell form (use the JSON exec form)" % word)
                continue
            if word == "HEALTHCHECK" and argv[:1] != ["/usr/lib/driftlab/healthcheck"]:
                problem(where, "HEALTHCHECK does not call /usr/lib/driftlab/healthcheck")
            if word == "ENTRYPOINT" and argv[:2] != ["/usr/bin/driftlabd", "serve"]:
                problem(where, "ENTRYPOINT is not /usr/bin/driftlabd serve")
            if word == "ENTRYPOINT" and "/var/lib/driftlab/driftlab.db" not in argv:
                problem(where, "ENTRYPOINT does not keep the database in /var/lib/driftlab")

    for required in ("FROM", "USER", "HEALTHCHECK", "VOLUME", "EXPOSE", "ENTRYPOINT", "STOPSIGNAL"):
        if required not in kinds:
            problem(name, "no %s" % required)
    users = [rest for _, word, rest in ins if word == "USER"]
    if users:
        user = users[-1].split(":")[0]
        if not user.isdigit():
            problem(name, "USER %s is not numeric (Kubernetes cannot check runAsNonRoot)" % users[-1])
        elif int(user) == 0:
            problem(name, "USER is root")
        elif k8s_uid is not None and int(user) != k8s_uid:
            problem(name, "USER %s is not the manifests' runAsUser %d" % (user, k8s_uid))
    if not any(w == "VOLUME" and "/var/lib/driftlab" in r for _, w, r in ins):
        problem(name, "no VOLUME /var/lib/driftlab")
    if not any(w == "EXPOSE" and re.search(r"\b50051\b", r) for _, w, r in ins):
        problem(name, "no EXPOSE 50051")
    if not any(w == "STOPSIGNAL" and r.strip() == "SIGTERM" for _, w, r in ins):
        problem(name, "STOPSIGNAL is not SIGTERM (driftlabd drains on SIGTERM)")


# ---------------------------------------------------------------------------------------------
# Kubernetes manifests
# ---------------------------------------------------------------------------------------------
def flag(args, name):
    """The value after `name` in an argument list, or None."""
    for i, a in enumerate(args):
        if a == name and i + 1 < len(args):
            return args[i + 1]
        if a.startswith(name + "="):
            return a.split("=", 1)[1]
    return None


def probe_ok(where, probe, what):
    if not isinstance(probe, dict):
        problem(where, "no %s" % what)
        return
    if "grpc" in probe:
        if probe["grpc"].get("port") != 50051:
            problem(where, "%s: grpc probe not on port 50051" % what)
        return
    cmd = (probe.get("exec") or {}).get("command") or []
    if cmd[:1] != ["/usr/lib/driftlab/healthcheck"]:
        problem(where, "%s: neither a grpc probe nor the packaged health check" % what)
    elif flag(cmd, "--server") not in (None, "127.0.0.1:50051"):
        problem(where, "%s: the health check asks %s, not 127.0.0.1:50051" % (what, flag(cmd, "--server")))
    timeout = probe.get("timeoutSeconds", 1)
    inner = float(flag(cmd, "--timeout") or 5)
    if cmd and inner >= timeout:
        problem(where, "%s: the health check's --timeout %g is not below timeoutSeconds %s"
                % (what, inner, timeout))


def check_statefulset(where, sts, services):
    spec = sts.get("spec") or {}
    if spec.get("replicas") != 1:
        problem(where, "replicas is %r, not 1 (SQLite has one writer)" % spec.get("replicas"))
    governing = services.get(spec.get("serviceName"))
    if governing is None:
        problem(where, "serviceName %r is not a Service of these manifests" % spec.get("serviceName"))
    elif (governing.get("spec") or {}).get("clusterIP") != "None":
        problem(where, "serviceName %r is not headless" % spec.get("serviceName"))
    tmpl = spec.get("template") or {}
    labels = (tmpl.get("metadata") or {}).get("labels") or {}
    match = (spec.get("selector") or {}).get("matchLabels") or {}
    if not match or any(labels.get(k) != v for k, v in match.items()):
        problem(where, "selector.matchLabels %r does not match the pod labels %r" % (match, labels))
    pod = tmpl.get("spec") or {}
    psc = pod.get("securityContext") or {}
    if psc.get("runAsNonRoot") is not True:
        problem(where, "pod securityContext.runAsNonRoot is not true")
    uid = psc.get("runAsUser")
    if not isinstance(uid, int) or uid == 0:
        problem(where, "pod securityContext.runAsUser %r is not a non-zero UID" % uid)
    if (psc.get("seccompProfile") or {}).get("type") != "RuntimeDefault":
        problem(where, "pod seccompProfile is not RuntimeDefault")
    if pod.get("automountServiceAccountToken") is not False:
        problem(where, "the pod mounts a service account token it does not need")

    claims = {c["metadata"]["name"]: c for c in spec.get("volumeClaimTemplates") or []}
    secrets = {v["name"]: v["secret"] for v in pod.get("volumes") or [] if "secret" in v}
    containers = pod.get("containers") or []
    if len(containers) != 1:
        problem(where, "%d containers, expected the one driftlabd" % len(containers))
    for c in containers:
        cw = "%s: container %s" % (where, c.get("name"))
        csc = c.get("securityContext") or {}
        if csc.get("allowPrivilegeEscalation") is not False:
            problem(cw, "allowPrivilegeEscalation is not false")
        if csc.get("readOnlyRootFilesystem") is not True:
            problem(cw, "readOnlyRootFilesystem is not true")
        if "ALL" not in ((csc.get("capabilities") or {}).get("drop") or []):
            problem(cw, "capabilities.drop lacks ALL")
        if (csc.get("capabilities") or {}).get("add"):
            problem(cw, "adds capabilities")
        if csc.get("privileged"):
            problem(cw, "privileged")
        if csc.get("runAsUser") == 0:
            problem(cw, "runAsUser 0")
        res = c.get("resources") or {}
        for kind in ("requests", "limits"):
            for r in ("cpu", "memory"):
                if r not in (res.get(kind) or {}):
                    problem(cw, "resources.%s.%s missing" % (kind, r))
        probe_ok(cw, c.get("readinessProbe"), "readinessProbe")
        probe_ok(cw, c.get("livenessProbe"), "livenessProbe")
        if c.get("startupProbe") is not None:
            probe_ok(cw, c.get("startupProbe"), "startupProbe")
        if not any(p.get("containerPort") == 50051 for p in c.get("ports") or []):
            problem(cw, "no containerPort 50051")
        if str(c.get("image", "")).endswith(":latest") or ":" not in str(c.get("image", "")):
            problem(cw, "image %r is not pinned to a version" % c.get("image"))

        mounts = {m["mountPath"]: m for m in c.get("volumeMounts") or []}
        data = mounts.get("/var/lib/driftlab")
        if data is None or data["name"] not in claims:
            problem(cw, "/var/lib/driftlab is not mounted from a volumeClaimTemplate")
        else:
            modes = (claims[data["name"]].get("spec") or {}).get("accessModes") or []
            if modes != ["ReadWriteOnce"] and modes != ["ReadWriteOncePod"]:
                problem(cw, "the data volume's accessModes %r allow more than one writer" % modes)
        secret_dirs = []
        for path, m in mounts.items():
            if m["name"] in secrets:
                secret_dirs.append(path.rstrip("/") + "/")
                if m.get("readOnly") is not True:
                    problem(cw, "Secret %s mounted at %s is not readOnly" % (m["name"], path))
                mode = secrets[m["name"]].get("defaultMode", 0o644)
                if mode & 0o007:
                    problem(cw, "Secret %s is readable by others (defaultMode %o)" % (m["name"], mode))
        if "/tmp" not in mounts:
            problem(cw, "no writable /tmp (the root file system is read-only)")

        args = [str(a) for a in (c.get("command") or []) + (c.get("args") or [])]
        listen = flag(args, "--listen") or "127.0.0.1:50051"
        host = listen.rsplit(":", 1)[0].strip("[]")
        loopback = host in ("localhost", "::1") or host.startswith("127.")
        if not loopback and "--insecure" not in args:
            for need in ("--tls-cert", "--tls-key", "--auth-tokens"):
                value = flag(args, need)
                if value is None:
                    problem(cw, "--listen %s without %s (driftlabd refuses to start)" % (listen, need))
                elif not any(value.startswith(d) for d in secret_dirs):
                    problem(cw, "%s %s is not in a mounted Secret" % (need, value))
        grace = float(flag(args, "--grace") or 10)
        tgps = pod.get("terminationGracePeriodSeconds", 30)
        if tgps < grace + 5:
            problem(where, "terminationGracePeriodSeconds %s is not above --grace %g + 5 s" % (tgps, grace))
    return psc.get("runAsUser"), labels


def check_manifests(k8s_dir):
    files = sorted(glob.glob(os.path.join(k8s_dir, "*.yaml")))
    objects = []
    for path in files:
        name = "k8s/" + os.path.basename(path)
        with open(path) as f:
            try:
                docs = [d for d in yaml.safe_load_all(f) if d is not None]
            except yaml.YAMLError as e:
                problem(name, "not YAML: %s" % e)
                continue
        for d in docs:
            if not isinstance(d, dict):
                problem(name, "a document that is not a mapping")
                continue
            for key in ("apiVersion", "kind"):
                if not d.get(key):
                    problem(name, "an object without %s" % key)
            if d.get("kind") != "Kustomization" and not (d.get("metadata") or {}).get("name"):
                problem(name, "a %s without metadata.name" % d.get("kind"))
            objects.append((name, d))

    by_kind = {}
    for name, d in objects:
        by_kind.setdefault(d.get("kind"), []).append((name, d))
    services = {d["metadata"]["name"]: d for _, d in by_kind.get("Service", [])}
    uid, labels = None, {}
    sts = by_kind.get("StatefulSet", [])
    if len(sts) != 1:
        problem("k8s", "%d StatefulSets, expected 1" % len(sts))
    for name, d in sts:
        uid, labels = check_statefulset("%s: StatefulSet %s" % (name, d["metadata"]["name"]),
                                        d, services)
    if by_kind.get("Deployment") or by_kind.get("ReplicaSet") or by_kind.get("DaemonSet"):
        problem("k8s", "a Deployment/ReplicaSet/DaemonSet beside the StatefulSet")
    if not services:
        problem("k8s", "no Service")
    for name, d in by_kind.get("Service", []):
        where = "%s: Service %s" % (name, d["metadata"]["name"])
        spec = d.get("spec") or {}
        sel = spec.get("selector") or {}
        if not sel or any(labels.get(k) != v for k, v in sel.items()):
            problem(where, "selector %r does not select the StatefulSet's pods" % sel)
        ports = spec.get("ports") or []
        if not any(p.get("port") == 50051 and p.get("targetPort") in (50051, "grpc") for p in ports):
            problem(where, "no port 50051 to the pods' grpc port")
    for name, d in by_kind.get("Kustomization", []):
        listed = set(d.get("resources") or [])
        present = {os.path.basename(p) for p in files} - {"kustomization.yaml"}
        if listed != present:
            problem(name, "resources %s are not the manifests here %s" % (sorted(listed), sorted(present)))
    return uid


def main(argv):
    if len(argv) != 1:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    deploy = argv[0]
    uid = check_manifests(os.path.join(deploy, "k8s"))
    check_containerfile(os.path.join(deploy, "Containerfile"), uid, "build/driftlab_*_amd64.deb")
    for p in problems:
        print(p, file=sys.stderr)
    if problems:
        print("check_deploy_files: %d problems" % len(problems), file=sys.stderr)
        return 1
    print("check_deploy_files: Containerfile and %d manifests pass"
          % len(glob.glob(os.path.join(deploy, "k8s", "*.yaml"))))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
