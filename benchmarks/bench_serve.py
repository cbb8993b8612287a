"""rdsl serve under load: a real server process and 1, 10 and 100 concurrent clients.

Each client plays whole arm dialogues over HTTP (one kept-alive connection each): a wizard's
plan for the robot and a child whose recognitions it simulates. The benchmark prints turns
per second and the latency of a turn (p50, p99) at each load, then replays every session's
log and checks that it reaches the states the clients saw (nothing lost or mixed). Targets
on this 2-core machine: >= 1,000 turns/s and p99 <= 10 ms at 10 sessions.

    python benchmarks/bench_serve.py [--quick] [--log DIR]
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import random
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from serve_helpers import ARM_PATH, Child, Server, wizard  # noqa: E402


def client(url: str, dialogues: int, seed: int, latencies: list, ends: dict, stop_at: float,
           interval: float | None = None) -> None:
    host, port = url.removeprefix("http://").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=10)
    conn.connect()
    # http.client writes the headers and the body apart: without this, Nagle's algorithm and the
    # peer's delayed ACK hold every request back ~40 ms
    conn.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def call(method, path, body):
        conn.request(method, path, json.dumps(body), {"Content-Type": "application/json"})
        r = conn.getresponse()
        data = r.read()
        if r.status >= 300:
            raise RuntimeError(f"{r.status} {data[:200]!r}")
        return json.loads(data)

    rng = random.Random(seed)
    next_at = time.perf_counter() + (interval * rng.random() if interval else 0.0)  # robots out of step
    for d in range(dialogues):
        if time.monotonic() > stop_at:
            break
        out = call("POST", "/api/sessions", {"policy": False})
        name, step, child = out["session"], out["step"], Child(random.Random(rng.random()))
        for _ in range(200):  # bounded; an arm game takes 23 turns this way
            if step["done"]:
                break
            act = wizard(step["allowed"], rng)
            body = {"heard": child.answer(act, rng.uniform(0.5, 1.0), rng.uniform(0.5, 1.0)), "act": act}
            if interval is not None:  # a paced client: one turn per interval on its own clock
                time.sleep(max(0.0, next_at - time.perf_counter()))
                next_at += interval
            t = time.perf_counter()
            step = call("POST", f"/api/sessions/{name}/turns", body)["step"]
            latencies.append(time.perf_counter() - t)
        ends[name] = step["state"]
    conn.close()


def run_load(url: str, sessions: int, dialogues: int, limit: float,
             interval: float | None = None) -> tuple[float, list, dict]:
    latencies: list[float] = []
    ends: dict[str, int] = {}
    stop_at = time.monotonic() + limit
    threads = [threading.Thread(target=client, args=(url, dialogues, k, latencies, ends, stop_at, interval))
               for k in range(sessions)]
    t = time.perf_counter()
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    return time.perf_counter() - t, latencies, ends


def server_cpu(server: Server) -> float:
    """The server process's CPU seconds so far (Linux)."""
    fields = Path(f"/proc/{server.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def percentile(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer dialogues per client")
    ap.add_argument("--log", help="the log folder (default: a temporary one)")
    args = ap.parse_args()
    from rdsl.compiler.compile import compile_file
    from rdsl.runtime.session import Session

    game = compile_file(ARM_PATH)[0]
    log_dir = Path(args.log) if args.log else Path(tempfile.mkdtemp(prefix="rdsl-serve-bench-"))
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores; logs in {log_dir}")
    server = Server(str(ARM_PATH), "--log", str(log_dir))
    all_ends: dict[str, int] = {}
    try:
        for sessions, dialogues in ((1, 20), (10, 6), (100, 1)):
            if args.quick:
                dialogues = max(1, dialogues // 3)
            cpu_server, cpu_clients = server_cpu(server), time.process_time()
            wall, lat, ends = run_load(server.url, sessions, dialogues, limit=120.0)
            cpu_server, cpu_clients = server_cpu(server) - cpu_server, time.process_time() - cpu_clients
            all_ends.update(ends)
            print(f"{sessions:>4} concurrent sessions: {len(lat):,} turns in {wall:.1f} s = "
                  f"{len(lat) / wall:,.0f} turns/s; "
                  f"latency p50 {1000 * percentile(lat, 0.5):.2f} ms, p99 {1000 * percentile(lat, 0.99):.2f} ms"
                  + ("   (targets at 10: >= 1,000 turns/s, p99 <= 10 ms)" if sessions == 10 else ""))
            print(f"      CPU per turn: server {1e6 * cpu_server / len(lat):,.0f} µs, "
                  f"clients {1e6 * cpu_clients / len(lat):,.0f} µs "
                  f"(both on these {os.cpu_count()} cores)")
        # Saturated, a closed loop of N clients waits N / throughput on average (Little's law): at 10
        # sessions and 1,000 turns/s that is 10 ms, so p99 <= 10 ms cannot hold there. The latency a
        # robot sees is the paced one: 10 sessions each sending a turn every 20 ms (500 turns/s offered),
        # each on its own clock (started at a random point of the 20 ms), as independent robots are.
        wall, lat, ends = run_load(server.url, 10, 2 if args.quick else 6, limit=120.0, interval=0.02)
        all_ends.update(ends)
        print(f"  10 paced sessions (a turn every 20 ms each): {len(lat):,} turns, {len(lat) / wall:,.0f} turns/s; "
              f"latency p50 {1000 * percentile(lat, 0.5):.2f} ms, p99 {1000 * percentile(lat, 0.99):.2f} ms")
    finally:
        server.stop()
    bad = 0
    for name, state in all_ends.items():
        session = Session.resume(log_dir / f"{name}.jsonl", game)
        bad += session.current().state != state
        session.close()
    print(f"replayed {len(all_ends)} session logs: {len(all_ends) - bad} reach the states their clients saw, "
          f"{bad} do not")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
