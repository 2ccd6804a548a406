"""Cost of one EKF step (predict + one 9-row correlated update) per run, 18-state layout (15 base + ``omega``).

Run:  OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_ekf.py [--backend numba numpy] [--profile]

The structure is the paper's: strapdown F (pos-vel I, vel-att, vel-bias_acc, att-bias_gyro), ``omega`` rows dense
to vel, att, bias_gyro, omega; H of 9 rows on vel, att, bias_acc, bias_gyro, omega; M non-zero on vel and att rows.
Prints µs per run-step at N = 1, 10, 100, 1000 for each backend (the numba kernels and the numpy reference path),
the numba kernels' first-call (compile or cache-load) time, and the machine (CPU, numpy, numba, BLAS). Timing: the
least CPU time of this thread (``time.thread_time``: time spent descheduled by other processes on a shared machine
does not count) over several repeats of a block of steps.

``--against DIR [DIR ...]``: A/B of the numba step against other versions of the EKF (directories holding a
``navbench/`` package, e.g. a copy of the tree before a change) in this one process: each version's ``ekf.py`` and
``_ekf_kernels.py`` are loaded as separate modules and the step blocks of all versions interleaved, so that they see
the same machine load; ``--instances`` filters per version, as one filter's timing also depends on where its arrays
lie in memory. Prints, per version, the least µs per run-step of each filter and their median.
"""

from __future__ import annotations

import os

# One core, as the target is stated per core; set before numpy loads OpenBLAS. An explicit setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import io  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from contextlib import redirect_stdout  # noqa: E402

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from navbench.estimation.ekf import ErrorStateEKF, discretize_taylor, model_to_dense, predict_dense  # noqa: E402
from navbench.estimation.so3 import skew  # noqa: E402
from navbench.protocols import AidingResult, ErrorLayout, ErrorModel  # noqa: E402

LAYOUT = ErrorLayout().extended((("omega", 3),))
DT = 0.02  # s, the paper's filter rate (50 Hz)
M_ROWS = 9


def make_problem(n_runs: int, seed: int = 0):
    """A realistic model, aiding result and initial covariance for ``n_runs`` runs."""
    rng = np.random.default_rng(seed)
    mat_eb = Rotation.random(n_runs, random_state=seed).as_matrix()
    f_e = np.einsum("nij,nj->ni", mat_eb, np.array([0.2, -0.1, -9.8]) + rng.normal(0, 0.5, (n_runs, 3)))
    eye = np.eye(3)
    model = ErrorModel(
        F={
            ("pos", "vel"): eye,
            ("vel", "att"): -skew(f_e),
            ("vel", "bias_acc"): -mat_eb,
            ("att", "bias_gyro"): -mat_eb,
            ("omega", "vel"): rng.normal(0, 0.3, (n_runs, 3, 3)),
            ("omega", "att"): rng.normal(0, 0.3, (n_runs, 3, 3)),
            ("omega", "bias_gyro"): rng.normal(0, 0.3, (n_runs, 3, 3)),
            ("omega", "omega"): rng.normal(0, 0.3, (n_runs, 3, 3)) - 2 * eye,
        },
        G={
            ("vel", "acc"): mat_eb,
            ("att", "gyro"): mat_eb,
            ("bias_acc", "acc_rw"): -eye,
            ("bias_gyro", "gyro_rw"): -eye,
            ("omega", "vd"): eye,
        },
        psd={
            "acc": np.full(3, 1e-3**2),
            "gyro": np.full(3, 1e-4**2),
            "acc_rw": np.full(3, 1e-8),
            "gyro_rw": np.full(3, 1e-10),
            "vd": np.full(3, 1e-4),
        },
    )
    H = {name: rng.normal(0, 1, (n_runs, M_ROWS, 3)) for name in ("vel", "att", "bias_acc", "bias_gyro", "omega")}
    # M = E[w vᵀ] of a residual that re-uses the IMU noise (v = B w + v0): consistent with Qd (M = Qd B) and R ≥ I.
    qd_vel, qd_att = model.psd["acc"][0] * DT, model.psd["gyro"][0] * DT
    cross = {name: q * rng.normal(0, 1, (n_runs, 3, M_ROWS)) for name, q in (("vel", qd_vel), ("att", qd_att))}
    L = rng.normal(0, 0.3, (n_runs, M_ROWS, M_ROWS))
    R = L @ L.transpose(0, 2, 1) + np.eye(M_ROWS)
    result = AidingResult(
        z=rng.normal(0, 1, (n_runs, M_ROWS)), H=H, R=R, valid=np.ones(n_runs, bool), cross_cov=cross
    )
    std = np.array([5, 5, 5, 0.5, 0.5, 0.5, 0.02, 0.02, 0.02, 0.1, 0.1, 0.1, 0.08, 0.08, 0.08, 0.05, 0.05, 0.05])
    P0 = np.broadcast_to(np.diag(std**2), (n_runs, LAYOUT.size, LAYOUT.size))
    return model, result, P0


def _best(fn, steps: int, repeats: int) -> float:
    """Least thread CPU time of ``steps`` calls of ``fn``, over ``repeats`` blocks (s per call)."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.thread_time()
        for _ in range(steps):
            fn()
        best = min(best, time.thread_time() - t0)
    return best / steps


def time_steps(n_runs: int, steps: int, repeats: int, backend: str = "numba") -> dict[str, float]:
    """µs per run of a whole step (predict + update + reset), and of predict and update alone."""
    model, result, P0 = make_problem(n_runs)
    ekf = ErrorStateEKF(LAYOUT, P0, backend=backend)

    def step():
        ekf.predict(model, DT)
        ekf.update(result)
        ekf.reset()

    step()  # builds and caches the plans and scratch arrays (and compiles or loads the kernels)
    out = {
        "step": _best(step, steps, repeats),
        "predict": _best(lambda: ekf.predict(model, DT), steps, repeats),
        "update": _best(lambda: (ekf.update(result), ekf.reset()), steps, repeats),
    }
    assert not ekf.diverged.any()
    return {k: v / n_runs * 1e6 for k, v in out.items()}


def first_call_s() -> float:
    """Seconds of the first numba step in this process: the kernels' compile (cold cache) or cache load."""
    model, result, P0 = make_problem(4)
    t0 = time.perf_counter()
    ekf = ErrorStateEKF(LAYOUT, P0, backend="numba")
    ekf.predict(model, DT)
    ekf.update(result)
    return time.perf_counter() - t0


def time_dense_predict(n_runs: int, steps: int, repeats: int) -> dict[str, float]:
    """µs per run of the dense alternative (Φ, Qd by the same series, then ΦPΦᵀ + Qd) against the block predict.

    The dense timing starts from ready dense F and Qc (no assembly), which favours it.
    """
    model, _, P0 = make_problem(n_runs)
    ekf = ErrorStateEKF(LAYOUT, P0, backend="numpy")
    F, Qc = model_to_dense(model, LAYOUT, n_runs)
    x, P = ekf.x.copy(), ekf.P.copy()
    dense = _best(lambda: predict_dense(x, P, *discretize_taylor(F, Qc, DT)), steps, repeats)
    block = _best(lambda: ekf.predict(model, DT), steps, repeats)
    return {"dense predict": dense / n_runs * 1e6, "block predict": block / n_runs * 1e6}


def _load_version(tree: str, tag: str):
    """``ekf.py`` and ``_ekf_kernels.py`` of ``tree/navbench/estimation`` (or ``tree/navbench``, a tree from before
    the layers) as modules ``_ab_ekf_<tag>``, ``_ab_kern_<tag>``, copied into a scratch directory on ``sys.path``
    (importable by name, so numba caches their kernels next to the copies)."""
    import importlib
    import shutil
    import sys
    import tempfile

    scratch = os.path.join(tempfile.gettempdir(), "navbench-bench-ekf-ab")
    os.makedirs(scratch, exist_ok=True)
    if scratch not in sys.path:
        sys.path.insert(0, scratch)
    # navbench/estimation/ since the layers are folders; a tree from before that has them in navbench/.
    folder = os.path.join(tree, "navbench", "estimation")
    folder = folder if os.path.exists(os.path.join(folder, "ekf.py")) else os.path.join(tree, "navbench")
    for name, dst in (("_ekf_kernels.py", f"_ab_kern_{tag}.py"), ("ekf.py", f"_ab_ekf_{tag}.py")):
        src_path, dst_path = os.path.join(folder, name), os.path.join(scratch, dst)
        with open(src_path) as fh:
            text = fh.read()
        if os.path.exists(dst_path):
            with open(dst_path) as fh:
                if fh.read() == text:
                    continue
        shutil.copy(src_path, dst_path)
    kernels, ekf = importlib.import_module(f"_ab_kern_{tag}"), importlib.import_module(f"_ab_ekf_{tag}")
    ekf._KERNELS[:] = [kernels]  # its own kernels, not the installed navbench's
    return ekf


def compare_versions(trees: list[str], n_runs: int, blocks: int, instances: int = 3) -> list[tuple[str, list[float]]]:
    """Per version (this tree, then ``trees``): the least µs per run-step over ``blocks`` blocks of numba steps, for
    each of ``instances`` filters. Blocks are interleaved over versions and instances (order reversed every other
    round) in one process, so every version sees the same machine load. Several instances because the same code
    runs up to ~15 % faster or slower in one filter than in another (where its arrays happen to lie in memory)."""
    import hashlib

    import navbench.estimation.ekf

    versions = [("this tree", navbench.estimation.ekf)]
    versions += [(tree, _load_version(tree, hashlib.md5(os.path.abspath(tree).encode()).hexdigest()[:10]))
                 for tree in trees]  # fmt: skip
    model, result, P0 = make_problem(n_runs)
    steps = max(10, 10000 // n_runs)

    def block(ekf) -> float:
        t0 = time.thread_time()
        for _ in range(steps):
            ekf.predict(model, DT)
            ekf.update(result)
            ekf.reset()
        return (time.thread_time() - t0) / steps / n_runs * 1e6

    filters = [[module.ErrorStateEKF(LAYOUT, P0, backend="numba") for _ in range(instances)] for _, module in versions]
    flat = [ekf for group in filters for ekf in group]
    for ekf in flat:
        block(ekf)  # compile or load the kernels, build the plans
    best = [np.inf] * len(flat)
    for b in range(blocks):
        for i in range(len(flat)) if b % 2 == 0 else reversed(range(len(flat))):
            best[i] = min(best[i], block(flat[i]))
    assert not any(ekf.diverged.any() for ekf in flat)
    return [(label, best[v * instances:(v + 1) * instances]) for v, (label, _) in enumerate(versions)]


def machine() -> str:
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    buf = io.StringIO()
    with redirect_stdout(buf):
        np.show_config()
    blas = next((line.strip() for line in buf.getvalue().splitlines() if "openblas configuration" in line), "")
    env = {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")}
    try:
        import numba

        jit = f"numba {numba.__version__} (LLVM target {numba.config.CPU_NAME or 'host'})"
    except ImportError:
        jit = "numba not installed"
    return (
        f"CPU: {cpu} ({os.cpu_count()} logical cores) · Python {platform.python_version()} · numpy {np.__version__}"
        f" · {jit}\nBLAS: {blas or 'see numpy.show_config()'} · env {env}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", action="store_true", help="cProfile the N=100 case instead")
    parser.add_argument("--compare-dense", action="store_true", help="also time the dense predict")
    parser.add_argument("--runs", type=int, nargs="*", default=[1, 10, 100, 1000])
    parser.add_argument("--backend", nargs="*", default=["numba", "numpy"], choices=["numba", "numpy"])
    parser.add_argument("--against", nargs="+", metavar="DIR", help="A/B against the navbench/ of other trees")
    parser.add_argument("--blocks", type=int, default=30, help="interleaved blocks per filter (--against)")
    parser.add_argument("--instances", type=int, default=3, help="filters per version (--against)")
    args = parser.parse_args()
    print(machine())
    if args.against:
        for n_runs in args.runs:
            print(f"N = {n_runs}: numba step, µs per run-step, least of {args.blocks} interleaved blocks per filter")
            for label, best in compare_versions(args.against, n_runs, args.blocks, args.instances):
                print(f"  median {np.median(best):6.2f}  (filters: {' '.join(f'{t:.2f}' for t in best)})   {label}")
        return
    if "numba" in args.backend:
        print(f"numba kernels, first step in this process: {first_call_s():.2f} s (compile, or load from cache)")
    if args.profile:
        import cProfile
        import pstats

        cProfile.runctx(
            "time_steps(100, 300, 1, backend)", globals(), {"time_steps": time_steps, "backend": args.backend[0]},
            "/tmp/bench_ekf.prof",
        )
        pstats.Stats("/tmp/bench_ekf.prof").sort_stats("tottime").print_stats(25)
        return
    print(f"{'backend':>8} {'N':>6} {'step':>8} {'predict':>8} {'update':>8}   µs per run (step = predict + 9-row "
          "update + reset)")  # fmt: skip
    for backend in args.backend:
        for n_runs in args.runs:
            steps = min(2000, max(20, 20000 // n_runs))
            t = time_steps(n_runs, steps, 5, backend)
            print(f"{backend:>8} {n_runs:>6} {t['step']:>8.2f} {t['predict']:>8.2f} {t['update']:>8.2f}")
    if args.compare_dense:
        print(f"{'N':>6} {'dense':>8} {'block':>8}   µs per run, predict only")
        for n_runs in args.runs:
            steps = min(2000, max(20, 20000 // n_runs))
            t = time_dense_predict(n_runs, steps, 5)
            print(f"{n_runs:>6} {t['dense predict']:>8.2f} {t['block predict']:>8.2f}")


if __name__ == "__main__":
    main()
