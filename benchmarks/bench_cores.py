"""Benchmark: what this machine gives a second process, the ceiling of any 1 -> N rank speed-up.

Usage::

    python benchmarks/bench_cores.py [--procs 2] [--seconds 4] [--repeats 3] [--tag TAG]
                                     [--no-write]

Three kernels, each run by 1 process alone and by ``--procs`` processes at once (fresh
processes, one BLAS thread each, the same fixed work per process, sized so that one process
alone takes about ``--seconds``):

* **compute**: a compiled scalar loop that lives in registers (no memory traffic);
* **stream**: a compiled triad ``a = b + s c`` over arrays of 64 MiB (memory bandwidth);
* **micro**: the network RVE's warm step with tangent (500 fibrils, scene 2's law, batch of 30
  points: what one rank of the 3 x 5 benchmark of ``bench_reuse.py`` solves per sweep).

For each kernel the figure is the throughput ratio ``N T_1 / T_N`` (``T_N`` the wall time of the
slowest of N processes started together): N on N independent cores, less where the cores share
an execution unit (SMT siblings, an oversubscribed host) or memory bandwidth. The ``micro``
ratio is the most a perfectly balanced FE² run with no communication could gain from N ranks
here; ``bench_reuse.py`` measures the FE² load path against it. Repeats alternate alone /
together; the median is reported.

Prints a table and ``ceiling 1 -> N ranks, micro kernel: N.NN x``; writes
``benchmarks/results/bench_cores-<date>[-TAG].json`` with the machine information.
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
KERNELS = ("compute", "stream", "micro")


# ---------------------------------------------------------------------- kernels (child side)
def _compute_kernel():
    import numba

    @numba.njit(cache=False)
    def spin(n):
        x, y = 1.0, 0.5
        for _ in range(n):
            x = x * 0.999999 + y
            y = y * 0.999999 + 1e-9 * x
        return x + y
    spin(10)
    return lambda units: spin(units * 1_000_000)


def _stream_kernel():
    import numba
    import numpy as np

    @numba.njit(cache=False)
    def triad(a, b, c, s, reps):
        for _ in range(reps):
            for i in range(a.size):
                a[i] = b[i] + s * c[i]
        return a[0]
    n = 8 * 1024 * 1024                  # 64 MiB per array
    a, b, c = np.zeros(n), np.ones(n), np.ones(n)
    triad(a, b, c, 0.5, 1)               # compiles, and touches every page once
    return lambda units: triad(a, b, c, 0.5, units)


def _micro_kernel():
    import numpy as np

    from benchmarks._rve import F0, scene2_rve
    from fe2_dolfinx.micro.protocol import Kinematics
    m, state, want = scene2_rve()
    n = 30
    F = F0[None] + np.random.default_rng(1).uniform(-1e-3, 1e-3, (n, 2, 2))
    kin = Kinematics(F, np.zeros((n, 2, 2, 2)))
    st = state.take(np.zeros(n, int))
    m.evaluate(kin, st, want)

    def run(units):
        for _ in range(units):
            m.evaluate(kin, st, want)
    return run


def child(kernel: str, units: int, out: Path) -> dict:
    run = {"compute": _compute_kernel, "stream": _stream_kernel, "micro": _micro_kernel}[kernel]()
    out.with_suffix(".ready").touch()
    go = out.parent / "go"
    while not go.exists():                 # the processes of one trial start together
        time.sleep(0.001)
    t0, c0 = time.perf_counter(), time.process_time()
    run(units)
    return {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}


# ---------------------------------------------------------------------- parent
def trial(kernel: str, units: int, procs: int) -> list:
    """Wall and CPU seconds of each of ``procs`` processes doing ``units`` of ``kernel``, started
    together once every process has set up (imports, compilation, the first solve)."""
    with tempfile.TemporaryDirectory() as td:
        ps = []
        for i in range(procs):
            out = Path(td) / f"{i}.json"
            ps.append((out, subprocess.Popen(
                [sys.executable, str(Path(__file__).resolve()), "--child", kernel, str(units),
                 str(out)], stdin=subprocess.DEVNULL)))
        while not all(out.with_suffix(".ready").exists() for out, _ in ps):
            if any(p.poll() not in (None, 0) for _, p in ps):
                break
            time.sleep(0.01)
        (Path(td) / "go").touch()
        for _, p in ps:
            if p.wait() != 0:
                raise SystemExit(f"bench_cores: the {kernel} child exited with {p.returncode}")
        return [json.loads(out.read_text()) for out, _ in ps]


def main(argv=None) -> int:
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--child":
        kernel, units, out = sys.argv[2:5]
        Path(out).write_text(json.dumps(child(kernel, int(units), Path(out))))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--procs", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=4.0, help="one process's time alone")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--kernels", nargs="+", default=list(KERNELS), choices=KERNELS)
    ap.add_argument("--tag", default="")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    if args.procs < 2:
        ap.error(f"--procs: expected at least 2 processes, got {args.procs}")
    from benchmarks._record import save_record
    load0 = os.getloadavg()
    rows = {}
    for k in args.kernels:
        probe = trial(k, 1, 1)[0]["wall_s"]
        units = max(1, round(args.seconds / max(probe, 1e-6)))
        alone, together = [], []
        for _ in range(args.repeats):
            alone.append(trial(k, units, 1)[0]["wall_s"])
            together.append(max(r["wall_s"] for r in trial(k, units, args.procs)))
        t1, tn = statistics.median(alone), statistics.median(together)
        rows[k] = {"units": units, "alone_s": alone, "together_s": together,
                   "throughput_ratio": args.procs * t1 / tn}
        print(f"  {k:8s} alone {t1:6.2f} s, {args.procs} at once {tn:6.2f} s: "
              f"{rows[k]['throughput_ratio']:.2f} x", flush=True)
    if "micro" in rows:
        print(f"ceiling 1 -> {args.procs} ranks, micro kernel: "
              f"{rows['micro']['throughput_ratio']:.2f} x")
    save_record("bench_cores", args, load0, {"kernels": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
