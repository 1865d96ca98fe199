"""Is a listening address free, and if not, who holds it? Asked before ``roar api`` prints its banner.

uvicorn binds only once it has started (and logged), so a second ``roar api``
on a busy port printed "ROAR API on http://..." and then "address already in
use". :func:`check` binds a throw-away socket first, without SO_REUSEPORT
(which would let a second server of the same user share the port), and on
Linux names the process that listens there, from /proc.
"""

from __future__ import annotations

import errno
import os
import socket
from pathlib import Path


class PortInUse(OSError):
    """The address is taken; the message names the holder where it can, and what to do."""


def check(host: str, port: int) -> None:
    """Raise PortInUse (or the OSError of an address that cannot be bound at all) unless ``host:port`` is free."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn: TIME_WAIT is no obstacle
        try:
            probe.bind((host, port))
        except OSError as exc:
            if exc.errno != errno.EADDRINUSE:
                raise
            holder = holder_of(port)
            who = f" by {holder}" if holder else ""
            raise PortInUse(errno.EADDRINUSE, f"port {port} on {host} is in use{who}: stop it, or choose another "
                            "port with --port (or ROAR_API_PORT)") from exc  # fmt: skip


def holder_of(port: int, proc: Path = Path("/proc")) -> str | None:
    """'pid 1234 (roar api --port 8000)' for the process listening on ``port``, or None when it cannot be told."""
    inodes = _listening_inodes(port, proc)
    if not inodes:
        return None
    for pid in (p for p in _pids(proc)):
        try:
            links = {os.readlink(fd) for fd in (proc / pid / "fd").iterdir()}
        except OSError:  # gone, or not ours to read
            continue
        if links & {f"socket:[{inode}]" for inode in inodes}:
            try:
                command = (proc / pid / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
            except OSError:
                command = ""
            return f"pid {pid}" + (f" ({command})" if command else "")
    return None


def _listening_inodes(port: int, proc: Path) -> set[str]:
    found = set()
    for table in ("tcp", "tcp6"):
        try:
            lines = (proc / "net" / table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 9 and fields[3] == "0A" and int(fields[1].rsplit(":", 1)[1], 16) == port:  # 0A: LISTEN
                found.add(fields[9])
    return found


def _pids(proc: Path) -> list[str]:
    try:
        return sorted((p.name for p in proc.iterdir() if p.name.isdigit()), key=int)
    except OSError:
        return []
