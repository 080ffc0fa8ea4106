"""Do the tests have teeth? Break the code on purpose, one place at a time, and run the tests that
should catch it.

Each mutation below replaces one exact piece of a source file (found exactly once) in a scratch
copy of the repository, runs its tests there with pytest, and restores the file. A mutation is
*caught* when pytest reports failing tests; *MISSED* when they pass. A control run
of every listed test on the unbroken copy comes first: it must pass, or nothing is measured.

    python benchmarks/mutations.py                 # every mutation, table on stdout
    python benchmarks/mutations.py --only idw_power tie_rule --markdown results/mutations.md

The table is docs/testing.md's. Kernels of ``ops/_numba_kernels.py`` compile into a throwaway
cache when that file is broken, so the unbroken kernels stay cached for the other runs.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutation:
    name: str
    what: str  # the property broken, in words
    path: str  # relative to the repository
    old: str
    new: str
    tests: tuple[str, ...]


MUTATIONS = [
    Mutation("ball_radius", "an op's radius: the ball query's CPU kernel takes points 5 % beyond the radius",
             "src/meteornet/ops/_numba_kernels.py", "                            if d < rr:\n",
             "                            if d < rr * 1.1025:\n", ("tests/ops/test_ball_query.py",)),
    Mutation("tie_rule", "a tie rule: at equal distance a full neighbour buffer keeps the higher index, not the lower",
             "src/meteornet/ops/_numba_kernels.py",
             "            if d > bd[k - 1] or (d == bd[k - 1] and i > bi[k - 1]):",
             "            if d > bd[k - 1] or (d == bd[k - 1] and i < bi[k - 1]):",
             ("tests/ops/test_ball_query.py", "tests/ops/test_knn.py")),
    Mutation("idw_power", "the IDW power: weights 1 / d^p become 1 / d^(2p)",
             "src/meteornet/ops/interpolate.py", "d2.clamp_min(eps).pow(-p / 2)", "d2.clamp_min(eps).pow(-p)",
             ("tests/ops/test_interpolate.py",)),
    Mutation("chain_accumulation", "chained-flow accumulation: each backward step starts again from the point itself",
             "src/meteornet/ops/interpolate.py", "                cols[t][u - 1] = cols[t][u] + f\n",
             "                cols[t][u - 1] = points[:, t] + f\n", ("tests/ops/test_chain_flow.py",)),
    Mutation("fps_farthest", "farthest point sampling's update: the CPU kernel's running distance keeps the maximum",
             "src/meteornet/ops/_numba_kernels.py", "mind[k] = min(mind[k], ex * ex + ey * ey + ez * ez)",
             "mind[k] = max(mind[k], ex * ex + ey * ey + ez * ez)", ("tests/ops/test_fps.py",)),
    Mutation("synthia_backprojection", "a loader's back-projection: Synthia's x = -(u - cx) / f * z loses its sign",
             "src/meteornet/data/real/synthia.py", "cam = np.stack([-(u - cx) / f * depth,",
             "cam = np.stack([(u - cx) / f * depth,", ("tests/data/test_synthia.py",)),
    Mutation("miou_absent_class", "the metric's absent-class rule: a class neither present nor predicted counts as IoU 0",
             "src/meteornet/metrics/segmentation.py", "    iou = tp / union  # 0/0 -> NaN for a class never seen nor predicted\n",
             "    iou = torch.nan_to_num(tp / union, nan=0.0)\n", ("tests/metrics/test_metrics.py",)),
    Mutation("resume_rng", "resume's RNG state: a resumed run does not restore the torch / NumPy / Python generators",
             "src/meteornet/engine/trainer.py", "    set_rng_state(state[\"rng\"])\n", "    pass\n",
             ("tests/engine/test_trainer.py::test_resume_mid_epoch_ends_with_the_uninterrupted_weights",)),
    Mutation("onnx_index_dtype", "the export's index dtype: the ONNX ball query counts neighbours in int32, not int64",
             "src/meteornet/deploy/onnx_search.py", "_ints(2), keepdims=0), to=7), K)  # (g, C)",
             "_ints(2), keepdims=0), to=6), K)  # (g, C)", ("tests/deploy/test_onnx_ops.py",)),
    Mutation("stream_cache", "the stream's cache: the per-frame levels keep one frame more than the window",
             "src/meteornet/stream/__init__.py", "        self._levels: collections.deque = collections.deque(maxlen=T)\n",
             "        self._levels: collections.deque = collections.deque(maxlen=T + 1)\n", ("tests/test_stream.py",)),
    Mutation("run_lock", "the run lock: the OS lock is never taken (two runs may write one folder)",
             "src/meteornet/engine/run_lock.py",
             "    try:\n        fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)",
             "    return True\n    try:\n        fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)",
             ("tests/engine/test_run_folder.py::test_the_lock_in_one_process",
              "tests/engine/test_run_folder.py::test_two_processes_never_share_a_run_folder")),
    Mutation("meteor_time_offset", "the Meteor module's time offset: t - t' instead of the paper's t' - t",
             "src/meteornet/nn/set_abstraction.py", "return (t_nbr - t_centre.unsqueeze(-1)).to(dtype)",
             "return (t_centre.unsqueeze(-1) - t_nbr).to(dtype)",
             ("tests/nn/test_modules.py",)),
]


def _copy_tree(dst: Path) -> None:
    """The repository's files (tracked and untracked, not ignored) with their modification times."""
    names = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=REPO,
                           capture_output=True, text=True, check=True).stdout.split("\0")
    for name in filter(None, names):
        src = REPO / name
        if src.is_file():
            (dst / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / name)


def _pytest(root: Path, tests: tuple[str, ...], env: dict[str, str]) -> tuple[int, float, str]:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests], cwd=root,
                       env=env, capture_output=True, text=True)
    tail = [ln for ln in r.stdout.strip().splitlines() if ln.strip()][-1:] or [""]
    return r.returncode, time.perf_counter() - t0, tail[0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="+", metavar="NAME", help="these mutations only (default: all)")
    ap.add_argument("--markdown", help="also write the table to this file")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTATIONS if not args.only or m.name in args.only]
    unknown = set(args.only or ()) - {m.name for m in MUTATIONS}
    if unknown:
        ap.error(f"unknown mutations: {', '.join(sorted(unknown))}; known: {', '.join(m.name for m in MUTATIONS)}")
    with tempfile.TemporaryDirectory(prefix="meteornet-mutations-") as tmp:
        root = Path(tmp) / "repo"
        _copy_tree(root)
        env = {**os.environ, "PYTHONPATH": str(root / "src"), "PYTHONDONTWRITEBYTECODE": "1"}
        for m in chosen:  # every mutation applies as written, before anything runs
            text = (root / m.path).read_text()
            if text.count(m.old) != 1:
                raise SystemExit(f"{m.name}: {m.path} holds the text to break {text.count(m.old)} times (expected once)")
        control = tuple(dict.fromkeys(t for m in chosen for t in m.tests))
        rc, secs, tail = _pytest(root, control, env)
        print(f"control (nothing broken): {len(control)} test targets, exit {rc}, {secs:.0f} s: {tail}", flush=True)
        if rc != 0:
            raise SystemExit("the control run fails: fix the tests before measuring their teeth")
        rows = []
        for m in chosen:
            path = root / m.path
            original = path.read_text()
            path.write_text(original.replace(m.old, m.new))
            run_env = dict(env)
            if m.path.endswith("_numba_kernels.py"):  # the broken kernels compile into a cache of their own
                run_env["NUMBA_CACHE_DIR"] = str(Path(tmp) / f"numba-{m.name}")
            try:
                rc, secs, tail = _pytest(root, m.tests, run_env)
            finally:
                shutil.copy2(REPO / m.path, path)  # the original bytes and time: caches stay valid
            # caught: tests failed (exit 1; 2 when -x stops the workers of pytest-xdist early)
            verdict = "MISSED" if rc == 0 else "caught" if re.search(r"\d+ failed", tail) else f"error (exit {rc})"
            rows.append((m, verdict, secs, tail))
            print(f"{m.name:24s} {verdict:8s} {secs:6.0f} s  {tail}", flush=True)
    lines = ["| break | where | tests run | result | seconds |", "|---|---|---|---|---|"]
    for m, verdict, secs, tail in rows:
        tests = ", ".join(f"`{t.removeprefix('tests/')}`" for t in m.tests)
        lines.append(f"| {m.what} | `{m.path.removeprefix('src/meteornet/')}` | {tests} | {verdict} ({tail}) | {secs:.0f} |")
    table = "\n".join(lines)
    print("\n" + table)
    if args.markdown:
        Path(args.markdown).write_text(table + "\n")
    return 0 if all(v == "caught" for _, v, _, _ in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
