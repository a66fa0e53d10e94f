"""One ``sepengine serve`` per port, and who holds a port that is taken.

The supervisor's API sockets use ``SO_REUSEPORT`` so that its API processes share the port (see
``app.serve.bind``).  Linux lets any process of the same user join such a port, so a second
``serve`` used to start silently and the kernel split the requests between two databases.  Before
binding, the supervisor therefore claims the port: it binds an abstract Unix socket named after
the port (``@sepengine-serve-port-8000``).  Only one process can bind a name; the kernel frees it
when the process dies, however it dies, so a SIGKILLed supervisor never blocks the next start, and
there is no file to clean up.  The name holds the port alone, not the address: two ``serve`` on
one port but different addresses are refused too (wildcards overlap everything anyway).  Abstract names live in the network namespace, like TCP ports, so
two containers with their own network each have their own port 8000 and their own claim.  (On a
system without abstract sockets, an ``flock`` on a file in the temporary directory does the same.)

A port taken by some other program is found by the bind itself (``EADDRINUSE``), or, for a
program of the same user that also uses ``SO_REUSEPORT``, by looking for its listening socket in
``/proc/net/tcp*`` first.  Either way the holder is named when ``/proc`` tells it (the socket's
inode, then the process whose descriptors include it): best effort, only for the user's own
processes.

The API processes of a supervisor that was SIGKILLed stop by themselves within a second or two
(``PR_SET_PDEATHSIG``); a new ``serve`` waits for their sockets to close rather than refusing,
and SIGKILLs them if they have not gone after ``ORPHAN_GRACE_S``.
"""

from __future__ import annotations

import ipaddress
import logging
import os
import signal
import socket
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO

#: How long a new supervisor waits for the API processes of a dead one to close their sockets, s.
ORPHAN_WAIT_S = 15.0
#: After this long it stops waiting politely and SIGKILLs them: they got SIGTERM when their
#: supervisor died, but a graceful uvicorn shutdown waits for its open connections, and on a
#: loaded machine it outlasted the 15 s (the next serve then exited 2 after having seen /readyz
#: answered by the orphans; tests/service/test_serve_port.py, CI at load average 10).
ORPHAN_GRACE_S = 3.0


class PortBusy(Exception):
    """The port is taken; the message is the one line to print."""


def claim_name(port: int) -> str:
    return f"sepengine-serve-port-{port}"


@dataclass
class Listener:
    """A listening TCP socket of this network namespace (a row of /proc/net/tcp or tcp6)."""

    address: ipaddress.IPv4Address | ipaddress.IPv6Address
    port: int
    inode: int


def _proc_address(hex_addr: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    """/proc/net/tcp* print an address as 32-bit words in host byte order, in hex."""
    raw = bytes.fromhex(hex_addr)
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4)) if sys.byteorder == "little" else raw
    addr = ipaddress.ip_address(words)
    if isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped is not None:
        return addr.ipv4_mapped
    return addr


def listeners(port: int, proc: Path = Path("/proc")) -> list[Listener]:
    """Every socket listening on ``port`` (state 0A), IPv4 and IPv6; empty where /proc is absent."""
    found: list[Listener] = []
    for name in ("tcp", "tcp6"):
        try:
            lines = (proc / "net" / name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) < 10 or f[3] != "0A":
                continue
            addr, _, hex_port = f[1].partition(":")
            if int(hex_port, 16) == port:
                found.append(Listener(_proc_address(addr), port, int(f[9])))
    return found


def overlaps(host: str, other: ipaddress.IPv4Address | ipaddress.IPv6Address) -> bool:
    """Whether a socket bound to ``other`` takes connections meant for ``host`` (same address, or
    either is a wildcard; an IPv6 wildcard without V6ONLY takes IPv4 too)."""
    try:
        mine = ipaddress.ip_address(host)
    except ValueError:  # a host name: it may resolve to anything
        return True
    if mine.is_unspecified or other.is_unspecified:
        return mine.version == other.version or (other.is_unspecified and other.version == 6)
    return mine == other


def socket_owners(inodes: set[int], proc: Path = Path("/proc")) -> dict[int, int]:
    """pid of a process holding each socket inode, for the processes whose descriptors we may read."""
    want = {f"socket:[{i}]": i for i in inodes}
    owners: dict[int, int] = {}
    if not want:
        return owners
    for d in proc.iterdir() if proc.is_dir() else ():
        if not d.name.isdigit():
            continue
        try:
            for fd in (d / "fd").iterdir():
                inode = want.get(os.readlink(fd))
                if inode is not None:
                    owners.setdefault(inode, int(d.name))
        except OSError:  # another user's process, or one that just exited
            continue
    return owners


def argv(pid: int, proc: Path = Path("/proc")) -> list[str]:
    try:
        raw = (proc / str(pid) / "cmdline").read_bytes()
    except OSError:
        return []
    return [a.decode(errors="replace") for a in raw.split(b"\0") if a]


def is_api_process(args: list[str]) -> bool:
    return "app.serve" in args and "--api-fd" in args


def is_supervisor(args: list[str]) -> bool:
    names = [Path(a).name for a in args[:2]]
    return ("app.serve" in args and "--api-fd" not in args) or ("sepengine" in names and "serve" in args)


def describe(pid: int | None) -> str:
    if pid is None:
        return "another program (its process could not be read)"
    args = argv(pid)
    what = ("a sepengine API process" if is_api_process(args) else
            "another sepengine serve" if is_supervisor(args) else "another program")
    cmd = " ".join(" ".join(args).split())  # one line, whatever the arguments hold
    return f"{what} (pid {pid}: {cmd[:100] or '?'})"


def _claim_holder(port: int, proc: Path = Path("/proc")) -> int | None:
    """pid of the process holding the abstract claim of ``port`` (from /proc/net/unix)."""
    try:
        lines = (proc / "net" / "unix").read_text().splitlines()[1:]
    except OSError:
        return None
    name = "@" + claim_name(port)
    inodes = {int(f[6]) for f in (line.split() for line in lines) if len(f) >= 8 and f[7] == name}
    owners = socket_owners(inodes, proc)
    return next(iter(owners.values()), None)


class PortClaim:
    """The supervisor's claim on a port, held until ``release`` (or the process's death)."""

    def __init__(self, port: int, handle: socket.socket | IO[bytes]) -> None:
        self.port = port
        self._handle = handle

    def fileno(self) -> int:
        return self._handle.fileno()

    def release(self) -> None:
        self._handle.close()


def claim(port: int) -> PortClaim:
    """Claim ``port`` for this supervisor or raise ``PortBusy`` naming the supervisor that has it."""
    if sys.platform.startswith("linux"):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            s.bind("\0" + claim_name(port))
        except OSError as e:
            s.close()
            raise PortBusy(f"port {port} is in use by {describe(_claim_holder(port))}; stop it or choose "
                           "another port (SEP_PORT or --port)") from e
        return PortClaim(port, s)
    import fcntl

    f = (Path(tempfile.gettempdir()) / f"{claim_name(port)}.lock").open("ab")  # held until release
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        f.close()
        raise PortBusy(f"port {port} is in use by another sepengine serve; stop it or choose another port "
                       "(SEP_PORT or --port)") from e
    return PortClaim(port, f)


def check_free(host: str, port: int, wait_s: float = ORPHAN_WAIT_S, log: logging.Logger | None = None) -> None:
    """Raise ``PortBusy`` if some process listens on ``host:port`` already.  The API processes of a
    sepengine supervisor that died (the claim is ours, so theirs is dead) are waited for, up to
    ``wait_s``: they are shutting down."""
    start = time.monotonic()
    deadline = start + wait_s
    announced = killed = False
    while True:
        taken = [li for li in listeners(port) if overlaps(host, li.address)]
        if not taken:
            return
        owners = socket_owners({li.inode for li in taken})
        pids = sorted(set(owners.values()))
        orphans = bool(pids) and len(owners) == len(taken) and all(is_api_process(argv(p)) for p in pids)
        if not orphans or time.monotonic() >= deadline:
            holder = pids[0] if pids else None
            raise PortBusy(f"port {port} is in use by {describe(holder)}; stop it or choose another port "
                           "(SEP_PORT or --port)")
        if not announced and log is not None:
            log.info("port %d: waiting for the API processes %s of a stopped supervisor to exit",
                                 port, pids)
            announced = True
        if not killed and time.monotonic() - start >= min(ORPHAN_GRACE_S, wait_s / 2):
            # Only API processes of a supervisor whose claim is dead reach this (``orphans``):
            # nothing else of anybody's is killed.
            for pid in pids:
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            if log is not None:
                log.warning("port %d: killed the API processes %s of a stopped supervisor, which had "
                            "not exited after %.0f s", port, pids, time.monotonic() - start)
            killed = True
        time.sleep(0.1)


def holder_of(host: str, port: int) -> str:
    """Who listens on ``host:port``, for the message of a bind that failed with EADDRINUSE."""
    taken = [li for li in listeners(port) if overlaps(host, li.address)]
    owners = socket_owners({li.inode for li in taken})
    return describe(next(iter(owners.values()), None))
