#!/usr/bin/python3
"""Runs a command under the seccomp filters a systemd unit asks for, without systemd: its
SystemCallFilter= lines (an allow list, then deny lists starting with ~) and
MemoryDenyWriteExecute=yes, with NoNewPrivileges=yes. This is how the tests check that
driftlabd works inside driftlabd.service's filters on a machine (or CI container) where systemd
is not running.

usage: sandbox_exec.py --unit FILE.service [--user NAME] [--strict] -- COMMAND [ARGS...]

--user switches to that user (and its group, no supplementary groups) first, as User= does;
as root, some libraries take other paths (SQLite fchown()s its journal, which ~@privileged
forbids), so a root caller should name an unprivileged user.

The groups are expanded from `systemd-analyze syscall-filter`, so the lists are the installed
systemd's. A filtered system call fails with EPERM (SystemCallErrorNumber=EPERM in the unit).
The MemoryDenyWriteExecute filter is systemd's (src/shared/seccomp-util.c): mmap with both
PROT_WRITE and PROT_EXEC, mprotect and pkey_mprotect adding PROT_EXEC, and shmat with SHM_EXEC
fail with EPERM. --strict kills the process instead (SIGSYS) on either filter, so that a call a
library would quietly survive shows up. The mount-namespace directives (ProtectSystem= and the
like) are not emulated.
"""
import ctypes
import ctypes.util
import os
import subprocess
import sys

SCMP_ACT_KILL_PROCESS = 0x80000000
SCMP_ACT_ALLOW = 0x7FFF0000
SCMP_ACT_ERRNO = lambda e: 0x00050000 | (e & 0xFFFF)  # noqa: E731
SCMP_CMP_MASKED_EQ = 7
PROT_WRITE, PROT_EXEC = 0x2, 0x4
SHM_EXEC = 0o100000
EPERM = 1


class ScmpArgCmp(ctypes.Structure):
    _fields_ = [("arg", ctypes.c_uint), ("op", ctypes.c_int),
                ("datum_a", ctypes.c_uint64), ("datum_b", ctypes.c_uint64)]


def syscall_groups():
    """{"@group": [members...]} from systemd-analyze syscall-filter (members may be groups)."""
    out = subprocess.run(["systemd-analyze", "syscall-filter"], check=True, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL).stdout
    groups, current = {}, None
    for line in out.splitlines():
        if line.startswith("@"):
            current = line.strip()
            groups[current] = []
        elif current and line.startswith("    ") and not line.strip().startswith("#"):
            groups[current].append(line.strip())
    return groups


def expand(names, groups, seen=None):
    seen = set() if seen is None else seen
    result = set()
    for n in names:
        if n.startswith("@"):
            if n in seen:
                continue
            seen.add(n)
            result |= expand(groups[n], groups, seen)
        else:
            result.add(n)
    return result


def unit_filters(path):
    """(allowed system calls or None, MemoryDenyWriteExecute) from a unit's [Service] lines."""
    groups = syscall_groups()
    allowed, mdwe = None, False
    with open(path) as f:
        for line in f:
            key, _, value = line.strip().partition("=")
            if key == "SystemCallFilter":
                deny = value.startswith("~")
                names = expand(value.lstrip("~").split(), groups)
                if deny:
                    allowed = (allowed if allowed is not None else set()) - names
                else:
                    allowed = (allowed or set()) | names
            elif key == "MemoryDenyWriteExecute":
                mdwe = value.strip().lower() in ("yes", "true", "1", "on")
    return allowed, mdwe


def main(argv):
    strict, unit, user = False, None, None
    while argv and argv[0] != "--":
        if argv[0] == "--strict":
            strict = True
        elif argv[0] == "--unit" and len(argv) > 1:
            unit = argv[1]
            argv = argv[1:]
        elif argv[0] == "--user" and len(argv) > 1:
            user = argv[1]
            argv = argv[1:]
        else:
            print(__doc__.strip(), file=sys.stderr)
            return 2
        argv = argv[1:]
    argv = argv[1:]
    if not argv or not unit:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    allowed, mdwe = unit_filters(unit)
    if allowed is None:
        print("sandbox_exec: %s has no SystemCallFilter= allow list" % unit, file=sys.stderr)
        return 2

    lib = ctypes.CDLL(ctypes.util.find_library("seccomp") or "libseccomp.so.2", use_errno=True)
    lib.seccomp_init.restype = ctypes.c_void_p
    lib.seccomp_init.argtypes = [ctypes.c_uint32]
    lib.seccomp_syscall_resolve_name.argtypes = [ctypes.c_char_p]
    lib.seccomp_rule_add_array.argtypes = [ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int,
                                           ctypes.c_uint, ctypes.POINTER(ScmpArgCmp)]
    lib.seccomp_load.argtypes = [ctypes.c_void_p]
    lib.seccomp_release.argtypes = [ctypes.c_void_p]
    deny = SCMP_ACT_KILL_PROCESS if strict else SCMP_ACT_ERRNO(EPERM)

    if user:
        import pwd
        pw = pwd.getpwnam(user)
        os.setgroups([])
        os.setgid(pw.pw_gid)
        os.setuid(pw.pw_uid)

    # NoNewPrivileges=yes (also what lets an unprivileged process load a filter).
    libc = ctypes.CDLL(None, use_errno=True)
    PR_SET_NO_NEW_PRIVS = 38
    if libc.prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_NO_NEW_PRIVS)")

    # MemoryDenyWriteExecute=: its own filter (the kernel applies every loaded filter).
    ctx = lib.seccomp_init(SCMP_ACT_ALLOW)
    rules = []
    if mdwe:
        rules = [("mmap", 2, PROT_WRITE | PROT_EXEC), ("mprotect", 2, PROT_EXEC),
                 ("pkey_mprotect", 2, PROT_EXEC), ("shmat", 2, SHM_EXEC)]
    for name, arg, mask in rules:
        nr = lib.seccomp_syscall_resolve_name(name.encode())
        cmp = ScmpArgCmp(arg, SCMP_CMP_MASKED_EQ, mask, mask)
        if lib.seccomp_rule_add_array(ctx, deny, nr, 1, ctypes.byref(cmp)) != 0:
            raise OSError("seccomp_rule_add (%s)" % name)
    if lib.seccomp_load(ctx) != 0:
        raise OSError("seccomp_load (MemoryDenyWriteExecute)")
    lib.seccomp_release(ctx)

    # SystemCallFilter=: an allow list; everything else is denied. Loaded last, since
    # the seccomp() call itself is outside it.
    ctx = lib.seccomp_init(deny)
    added = 0
    for name in sorted(allowed):
        nr = lib.seccomp_syscall_resolve_name(name.encode())
        if nr < 0:
            continue  # not a system call of this architecture
        if lib.seccomp_rule_add_array(ctx, SCMP_ACT_ALLOW, nr, 0, None) == 0:
            added += 1
    if lib.seccomp_load(ctx) != 0:
        raise OSError("seccomp_load (system call filter)")
    lib.seccomp_release(ctx)

    print("sandbox_exec: %d system calls allowed, W+X %s, others %s"
          % (added, "denied" if mdwe else "allowed", "kill" if strict else "fail with EPERM"),
          file=sys.stderr, flush=True)
    os.execvp(argv[0], argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
