"""Table generation throughput: local process pool vs Ray (one node, and two nodes on loopback).

    python benchmarks/ray_tables.py --sizes 8,24 --cpus 2

Every backend generates the same first N train samples (--seed) for two sizes N; the wall time
of the whole command is fitted as ``wall = fixed + N / rate``, so ``rate`` (samples/s once
running) and ``fixed`` (start-up: imports, the object set, Ray's cluster and workers) are
measured separately. Backends: ``local`` (--workers CPUS), ``ray`` (a local Ray cluster with
CPUS CPUs, started by the command), ``ray-2node`` (a head and one worker node started with
``ray start`` on 127.0.0.1, CPUS/2 CPUs each, joined with --ray-address: the README's
multi-node commands). All runs share one grasp cache, warmed first. The tables of all runs are
compared field by field (cpu_seconds aside).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
PORT = 6391


def _generate(n: int, out: str, cache: str, extra: list[str], seed: int) -> float:
    cmd = [sys.executable, "-m", "tasks.reorientation.generate", "--split", "train", "--num-samples", str(n),
           "--seed", str(seed), "--out", os.path.join(out, "shards"), "--final-dir", os.path.join(out, "final"),
           "--cache", cache, *extra]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=3600)
    if r.returncode != 0:
        raise SystemExit(f"benchmark run failed: {' '.join(cmd)}\n{r.stderr[-2000:]}")
    return time.perf_counter() - t0


class TwoNodes:
    """A Ray head and one worker node on loopback (``ray start --block``), stopped by pid."""

    def __init__(self, cpus_each: int):
        base = ["ray", "start", "--num-cpus", str(cpus_each), "--node-ip-address", "127.0.0.1", "--block",
                "--disable-usage-stats"]
        self.procs = [subprocess.Popen(base + ["--head", "--port", str(PORT), "--include-dashboard", "false"],
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
        self._wait(1)
        self.procs.append(subprocess.Popen(base + ["--address", f"127.0.0.1:{PORT}"],
                                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        self._wait(2)

    def _wait(self, nodes: int, timeout: float = 120) -> None:
        probe = ("import ray; ray.init(address='127.0.0.1:%d', logging_level='error'); "
                 "print(sum(n['Alive'] for n in ray.nodes()))" % PORT)
        t0 = time.time()
        while time.time() - t0 < timeout:
            r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
            if r.returncode == 0 and r.stdout.strip().splitlines()[-1:] == [str(nodes)]:
                return
            time.sleep(2)
        raise SystemExit(f"the loopback Ray cluster did not reach {nodes} nodes in {timeout:.0f} s")

    def stop(self) -> None:
        for p in reversed(self.procs):
            p.send_signal(signal.SIGTERM)
            p.wait(120)


def _tables_agree(folders: list[str]) -> bool:
    from tasks.reorientation.selfassess.tables import FIELDS, load_table
    t = [load_table(os.path.join(f, "final", "train.npz")) for f in folders]
    return all(a[k].tobytes() == t[0][k].tobytes() for a in t[1:] for k in FIELDS if k != "cpu_seconds")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="8,24", help="two sample counts N (comma-separated)")
    p.add_argument("--cpus", type=int, default=2)
    p.add_argument("--backends", default="local,ray,ray-2node")
    p.add_argument("--seed", type=int, default=0, help="the generator's --seed")
    a = p.parse_args()
    sizes = [int(x) for x in a.sizes.split(",")]
    work = tempfile.mkdtemp(prefix="ray-bench-")
    cache = os.path.join(work, "cache")
    t = _generate(max(sizes), os.path.join(work, "warm"), cache, ["--workers", str(a.cpus)], a.seed)
    print(f"grasp cache warmed by a local run of {max(sizes)} samples in {t:.1f} s")
    flags = {"local": ["--workers", str(a.cpus)], "ray": ["--backend", "ray", "--workers", str(a.cpus)],
             "ray-2node": ["--backend", "ray", "--ray-address", f"127.0.0.1:{PORT}"]}
    rows, folders = [], []
    for b in a.backends.split(","):
        nodes = TwoNodes(max(1, a.cpus // 2)) if b == "ray-2node" else None
        try:
            walls = []
            for n in sizes:
                out = os.path.join(work, f"{b}-{n}")
                walls.append(_generate(n, out, cache, flags[b], a.seed))
                folders.append(out)
                print(f"{b:9s} N={n:3d}  wall {walls[-1]:6.1f} s  {n / walls[-1]:.3f} samples/s (whole command)")
        finally:
            if nodes:
                nodes.stop()
        slope = (walls[1] - walls[0]) / (sizes[1] - sizes[0])
        rows.append((b, 1 / slope, walls[0] - sizes[0] * slope))
    print(f"\nfit wall = fixed + N / rate over N = {sizes} ({a.cpus} CPUs; machine shared with other jobs)")
    base = rows[0][1]
    for b, rate, fixed in rows:
        print(f"{b:9s} rate {rate:.3f} samples/s  ({rate / base:.2f}x {rows[0][0]})  fixed {fixed:5.1f} s")
    same = _tables_agree([f for f in folders if f.endswith(f"-{sizes[1]}")])
    print(f"tables of all backends identical (cpu_seconds aside): {same}")
    print(f"load average during the run: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    if not same:
        sys.exit(1)


if __name__ == "__main__":
    main()
