"""How long a `roar` process is exposed to SIGTERM: from execve to its handler, per entry point.

    python -m benchmarks.signal_window [--runs 15] [--record]

Until the handler of ``roar.shutdown`` is installed, a SIGTERM kills the
process with the default action (status −15) instead of stopping it
cleanly. strace (``--seccomp-bpf``: only execve and rt_sigaction stop the
process) stamps the ``execve`` and the ``rt_sigaction`` that installs a
handler for SIGTERM; the window is the time between them. The baseline is
the interpreter's own start: a bare ``python -c`` that installs a handler as
its first statement, from the same virtual environment (site, .pth files).
Each entry runs ``worker`` against an unreachable database, so it exits once
it has tried to connect. Needs strace.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.common import record, stamp, table

BIN = Path(sys.executable).parent
BASELINE = "python -c (interpreter start, baseline)"
ENTRIES = {
    BASELINE: [sys.executable, "-c", "import _signal; _signal.signal(_signal.SIGTERM, lambda *a: None)"],
    "roar worker (console script)": [str(BIN / "roar"), "worker"],
    "python -m roar worker": [sys.executable, "-m", "roar", "worker"],
    "python -m roar.cli worker": [sys.executable, "-m", "roar.cli", "worker"],
}
HANDLER = re.compile(r"rt_sigaction\(SIGTERM, \{sa_handler=0x")  # installing a handler, not SIG_DFL or a query


def window(command: list[str], env: dict[str, str]) -> float:
    """Milliseconds from execve to the rt_sigaction that gives SIGTERM a handler, for one run of ``command``."""
    with tempfile.NamedTemporaryFile("r", suffix=".strace") as trace:
        subprocess.run(["strace", "--seccomp-bpf", "-f", "-ttt", "-e", "trace=execve,rt_sigaction", "-e",
                        "signal=none", "-o", trace.name, *command], env=env, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, timeout=300, check=False)  # fmt: skip
        lines = trace.read().splitlines()
    started = float(lines[0].split()[1])
    installed = next(float(line.split()[1]) for line in lines if HANDLER.search(line))
    return (installed - started) * 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=15, help="runs of each entry point (interleaved)")
    parser.add_argument("--record", action="store_true", help="write the table into docs/benchmarks.md")
    args = parser.parse_args()
    if shutil.which("strace") is None:
        sys.exit("this benchmark needs strace (apt-get install strace)")
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROAR_")}
    env["ROAR_DATABASE_URL"] = "postgresql://nobody@127.0.0.1:1/none"  # refused at once: the worker exits 3
    load = os.getloadavg()
    runs: dict[str, list[float]] = {name: [] for name in ENTRIES}
    for _ in range(args.runs):  # interleaved, so that a change of load falls on every entry alike
        for name, command in ENTRIES.items():
            runs[name].append(window(command, env))
    base = statistics.median(runs[BASELINE])
    rows = [[name, f"{statistics.median(ms):.1f} ms", f"{max(ms):.1f} ms", f"{statistics.median(ms) / base:.2f}×"]
            for name, ms in runs.items()]  # fmt: skip
    text = table(["entry point", "execve → SIGTERM handler (median)", "max", "÷ interpreter start"], rows)
    text += f"\n\n{args.runs} runs each; load average at the start {load[0]:.1f} (1 min), {load[1]:.1f} (5 min)."
    print(text)
    if args.record:
        command = f"python -m benchmarks.signal_window --runs {args.runs} --record"
        record("signal-window", f"## The start-up window for SIGTERM (issue 21)\n\n{stamp(command)}\n\n{text}")


if __name__ == "__main__":
    main()
