"""`roar api --workers 2`: two processes, one listening socket each, connections spread over both."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from roar.api.serve import free_port
from roar.api.workers import balanced_workers_supported

pytestmark = pytest.mark.skipif(not balanced_workers_supported(), reason="SO_REUSEPORT balancing is Linux's")


def socket_inodes(pid: int) -> set[int]:
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(int(target[8:-1]))
    return inodes


def tcp_sockets(port: int, state: str) -> set[int]:
    """Inodes of the IPv4 sockets on local ``port`` in ``state`` (0A listening, 01 established)."""
    found = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        if int(fields[1].split(":")[1], 16) == port and fields[3] == state:
            found.add(int(fields[9]))
    return found


def roar_api(port: int) -> list[str]:
    return [sys.executable, "-m", "roar.cli", "api", "--port", str(port), "--workers", "2"]


def environment(db) -> dict[str, str]:
    """This process's environment with every ROAR_* replaced by the test database's URL."""
    return {**{k: v for k, v in os.environ.items() if not k.startswith("ROAR_")}, "ROAR_DATABASE_URL": db.database_url}


def children(pid: int) -> list[int]:
    tasks = Path(f"/proc/{pid}/task")
    return [int(c) for task in tasks.iterdir() for c in (task / "children").read_text().split()]


def accepted_by(workers: list[int], port: int, client_port: int) -> int | None:
    """The worker holding the server side of the connection from ``client_port``; None until one accepted it.

    Until accept(), the kernel's socket has no file (inode 0 in /proc/net/tcp) and no process holds it.
    """
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        local, remote, inode = int(fields[1].split(":")[1], 16), int(fields[2].split(":")[1], 16), int(fields[9])
        if local == port and remote == client_port and inode:
            return next((pid for pid in workers if inode in socket_inodes(pid)), None)
    return None


def health(sock: socket.socket) -> bytes:
    """GET /v1/health over an open connection (HTTP/1.1, kept alive); the response's status line."""
    sock.sendall(b"GET /v1/health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
    response = b""
    while b"\r\n\r\n" not in response:
        chunk = sock.recv(65536)
        assert chunk, f"connection closed after {response!r}"
        response += chunk
    head, _, body = response.partition(b"\r\n\r\n")
    headers = dict(line.split(b":", 1) for line in head.split(b"\r\n")[1:])
    length = int(next(value for name, value in headers.items() if name.lower() == b"content-length"))
    while len(body) < length:
        body += sock.recv(65536)
    return head.split(b"\r\n")[0]


def test_two_workers_each_listen_and_share_the_connections(db):
    """Each worker has its own listening socket, and the kernel spreads new connections over both.

    Each connection is traced to the worker that accepted it as it is made (its server side, in /proc), then
    served over HTTP by that worker. Counting them all at the end instead counted 39 of 40 on a loaded machine:
    opening 40 clients took longer than uvicorn's 5 s keep-alive, which had closed the first ones.
    """
    port = free_port()
    server = subprocess.Popen(roar_api(port), env=environment(db), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    connections: list[socket.socket] = []
    try:
        deadline = time.monotonic() + 60
        while len(tcp_sockets(port, "0A")) < 2:
            assert server.poll() is None, server.stderr.read().decode()
            assert time.monotonic() < deadline, "the workers did not start"
            time.sleep(0.2)
        workers = [pid for pid in children(server.pid) if socket_inodes(pid) & tcp_sockets(port, "0A")]
        assert len(workers) == 2  # two processes, each with a listening socket of its own
        accepted = {pid: 0 for pid in workers}
        for _ in range(40):  # new connections, as a load generator opens them
            sock = socket.create_connection(("127.0.0.1", port), timeout=30)
            connections.append(sock)
            deadline = time.monotonic() + 60
            while (worker := accepted_by(workers, port, sock.getsockname()[1])) is None:
                assert time.monotonic() < deadline, "no worker accepted the connection"
                time.sleep(0.01)
            accepted[worker] += 1
            assert health(sock) == b"HTTP/1.1 200 OK"  # and that worker serves it
        assert min(accepted.values()) > 0, accepted  # all 40 on one worker: chance 2^-39
    finally:
        for sock in connections:
            sock.close()
        server.send_signal(signal.SIGTERM)
        assert server.wait(timeout=30) == 0
    with pytest.raises(OSError), socket.create_connection(("127.0.0.1", port), timeout=1):
        pass  # and nothing is left listening


def test_a_taken_port_is_a_clear_error(db):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = subprocess.run(roar_api(port), env=environment(db), capture_output=True, text=True, timeout=60)
    assert done.returncode == 1
    assert f"port {port} on 127.0.0.1 is in use by pid {os.getpid()} (" in " ".join(done.stderr.split())
    assert "ROAR API on" not in done.stdout


def test_sigterm_to_the_process_group_stops_every_api_process_cleanly(db):
    port = free_port()
    command = [sys.executable, "-m", "roar", *roar_api(port)[3:]]
    server = subprocess.Popen(command, env=environment(db), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              start_new_session=True)  # fmt: skip
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/v1/health", timeout=1).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        assert time.monotonic() < deadline, "the API did not start"
        time.sleep(0.2)
    os.killpg(server.pid, signal.SIGTERM)
    assert server.wait(timeout=30) == 0, server.stderr.read()
    deadline = time.monotonic() + 30
    while left := live_processes_of_group(server.pid):  # the workers exit after their parent has reaped them
        assert time.monotonic() < deadline, f"worker processes left behind: {left}"
        time.sleep(0.05)


def live_processes_of_group(pgid: int) -> list[str]:
    """Processes of the group that have not exited (an exited child nobody has reaped yet is a zombie: Z)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            found.append(stat.parent.name)
    return found


def started_workers(server: subprocess.Popen, count: int = 2) -> list[int]:
    """The API's worker processes, once ``count`` of them exist (spawned: they may still be importing)."""

    def workers_of(pid: int) -> list[int]:
        found = []
        for child in children(pid):
            try:
                if "spawn_main" in Path(f"/proc/{child}/cmdline").read_text():
                    found.append(child)
            except OSError:
                continue  # it has just exited
        return found

    deadline = time.monotonic() + 60
    while len(workers := workers_of(server.pid)) < count:
        assert server.poll() is None, "the API exited before its workers started"
        assert time.monotonic() < deadline, "the workers did not start"
        time.sleep(0.05)
    return workers


def blocked_signals(pid: int) -> int:
    """The signal mask of ``pid``'s main thread (bit n-1 for signal n)."""
    line = next(x for x in Path(f"/proc/{pid}/status").read_text().splitlines() if x.startswith("SigBlk:"))
    return int(line.split()[1], 16)


@pytest.mark.parametrize("started", [1, 2], ids=["while-the-parent-starts-the-second", "after-both-started"])
def test_ctrl_c_to_the_process_group_stops_the_api_without_a_traceback(db, started):
    """A terminal's Ctrl-C is a SIGINT to the whole group, workers included, even while they are still starting.

    With one worker seen the parent is still starting the other: a SIGINT it ignored then was lost (it served
    on); the workers, from their first instruction, hold SIGINT blocked: the parent alone handles it.
    """
    port = free_port()
    command = [sys.executable, "-m", "roar", *roar_api(port)[3:]]
    server = subprocess.Popen(command, env=environment(db), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True, start_new_session=True)  # fmt: skip
    workers = started_workers(server, count=started)  # they exist and are still importing: when Ctrl-C often comes
    assert all(blocked_signals(w) & (1 << (signal.SIGINT - 1)) for w in workers)
    os.killpg(server.pid, signal.SIGINT)
    # read stderr while waiting: a pipe nobody reads blocks a process that writes more than it holds
    _, errors = server.communicate(timeout=120)
    assert server.returncode == 0, errors
    assert "Traceback" not in errors


def test_the_workers_die_with_their_parent(db):
    """kill -9 of `roar api --workers 2` cannot stop its workers; the kernel does (PR_SET_PDEATHSIG)."""
    port = free_port()
    command = [sys.executable, "-m", "roar", *roar_api(port)[3:]]
    server = subprocess.Popen(command, env=environment(db), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)  # fmt: skip
    workers = started_workers(server)
    server.kill()
    server.wait()
    deadline = time.monotonic() + 15
    while any(
        Path(f"/proc/{w}").exists() and "Z" not in Path(f"/proc/{w}/stat").read_text().split()[2] for w in workers
    ):
        assert time.monotonic() < deadline, "a worker outlived its parent"
        time.sleep(0.2)


@pytest.mark.slow  # own processes
def test_a_second_api_on_a_busy_port_names_the_holder_before_any_banner(db):
    from roar.api import ports

    holder = subprocess.Popen([sys.executable, "-c", "import socket, time; s = socket.socket(); "
                               "s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1); s.bind(('127.0.0.1', 0)); "
                               "s.listen(); print(s.getsockname()[1], flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        port = int(holder.stdout.readline())
        env = {**os.environ, "ROAR_DATABASE_URL": db.database_url, "ROAR_API_PORT": str(port)}
        env.pop("ROAR_DATA_DIR", None)
        done = subprocess.run([sys.executable, "-m", "roar", "api"], env=env, capture_output=True, text=True,
                              timeout=60)  # fmt: skip
        assert done.returncode == 1
        assert "ROAR API on" not in done.stdout
        message = " ".join(done.stderr.split())
        assert f"port {port} on 127.0.0.1 is in use by pid {holder.pid} (" in message and "--port" in message
        with pytest.raises(ports.PortInUse):
            ports.check("127.0.0.1", port)
    finally:
        holder.kill()
        holder.wait()
    with socket.socket() as s:  # released: free again
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
    ports.check("127.0.0.1", port)
