"""How long `roar --help` takes, beside the Python interpreter's own start on the same machine, in the same run.

    python -m benchmarks.cli_start [--repeats 5] [--record]

Each command runs ``--repeats`` times as a fresh process (the median is the
figure: the first run also reads the files into the page cache). The floor
is ``python -c pass``; ``roar --version`` and ``roar plan --help`` show what a
small command and a group's help cost. Target (issue 21): ``roar --help`` ≤ 0.3 s.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

from benchmarks.common import record, stamp, table

ROAR = str(Path(sys.executable).with_name("roar"))
COMMANDS = {
    "python -c pass (the floor)": [sys.executable, "-c", "pass"],
    "roar --help": [ROAR, "--help"],
    "roar --version": [ROAR, "--version"],
    "roar plan --help": [ROAR, "plan", "--help"],
    "roar plan salad --help": [ROAR, "plan", "salad", "--help"],
}
TARGET = 0.3


def median_seconds(command: list[str], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True)
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5, help="runs of each command (the median is reported)")
    parser.add_argument("--record", action="store_true", help="write the table into docs/benchmarks.md")
    args = parser.parse_args()
    measured = {name: median_seconds(command, args.repeats) for name, command in COMMANDS.items()}
    floor = measured["python -c pass (the floor)"]
    rows = [[name, f"{seconds:.3f} s", f"{seconds / floor:.1f}×"] for name, seconds in measured.items()]
    text = table(["command", f"median of {args.repeats}", "× the interpreter's start"], rows)
    verdict = "met" if measured["roar --help"] <= TARGET else "NOT met"
    text += f"\n\n`roar --help`: {measured['roar --help']:.3f} s against the target of {TARGET} s: **{verdict}**."
    print(text)
    if args.record:
        command = f"python -m benchmarks.cli_start --repeats {args.repeats} --record"
        record("cli_start", f"## CLI start (issue 21, 26)\n\n{stamp(command)}\n\n{text}")


if __name__ == "__main__":
    main()
