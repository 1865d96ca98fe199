"""GET /v1/health against POST /v1/replacements, same server, same load: the health check must be the cheaper.

    python -m benchmarks.health [--seconds 10] [--connections 16] [--record]

The asyncio client of ``benchmarks.api`` (closed loop, keep-alive
connections) runs each endpoint in turn against the same `roar api` on the
same populated database (1,000 objects × 20 action-roles). The ratio is
health's throughput over the replacement query's, measured in one run.
"""

from __future__ import annotations

import argparse

from benchmarks.api import _latency_row, populated_server, replacement_latency, start_api
from benchmarks.common import record, stamp, table
from roar.api.serve import free_port

HEALTH = [b"GET /v1/health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each run")
    parser.add_argument("--connections", type=int, default=16, help="keep-alive client connections")
    parser.add_argument("--workers", type=int, default=1, help="uvicorn worker processes")
    parser.add_argument("--record", action="store_true", help="write the table into docs/benchmarks.md")
    args = parser.parse_args()
    with populated_server() as (url, _):
        port = free_port()
        api = start_api(url, port, args.workers)
        try:
            health = replacement_latency(port, args.seconds, requests=HEALTH, connections=args.connections)
            replacements = replacement_latency(port, args.seconds, connections=args.connections)
        finally:
            api.terminate()
            api.wait()
    rows = [_latency_row("GET /v1/health", health), _latency_row("POST /v1/replacements (baseline)", replacements)]
    ratio = health["rate"] / replacements["rate"]
    text = table(["endpoint", "requests", "throughput", "p50", "p99", "errors", "p99 ≤ 20 ms (issue 7)"], rows)
    text += f"\n\nhealth / replacements throughput: **{ratio:.2f}×** (target: > 1, the cheapest call there is)"
    print(text)
    if args.record:
        command = f"python -m benchmarks.health --seconds {args.seconds:.0f} --connections {args.connections} --record"
        record("health", f"## Health check (issue 12)\n\n{stamp(command)}\n\n{args.connections} connections, "
                         f"{args.workers} API worker(s), closed loop.\n\n{text}")  # fmt: skip


if __name__ == "__main__":
    main()
