"""Registers, spills and shared memory of every Triton kernel configuration, compiled ahead of
time for real NVIDIA GPUs on a machine without one (Triton's compiler, then the ``ptxas`` its
wheel carries, ``-v``).

    python benchmarks/triton_registers.py                  # the table for sm_80, sm_89, sm_90
    python benchmarks/triton_registers.py --arch 90 --json # one line of JSON per configuration

Configurations: FPS at every block the dispatch picks (clouds of 16 .. 16,384 points resident
in registers, larger ones streamed), and the selection kernel (ball query nearest / first, with
one query position or one per frame, and kNN) for k = 1 .. 128 at the block of clouds of 256
points or more (smaller clouds get smaller blocks, which hold fewer values per thread;
``--all-blocks`` lists those too). The occupancy column is what the registers allow:
threads per block x registers against the 65,536 registers of an SM (sm_80 / 89 / 90).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time

os.environ.pop("TRITON_INTERPRET", None)  # compile for the GPU, not the interpreter

import triton  # noqa: E402
from triton.backends.compiler import GPUTarget  # noqa: E402
from triton.compiler import ASTSource  # noqa: E402

from meteornet.ops import _triton_kernels as TK  # noqa: E402

PTXAS = os.path.join(os.path.dirname(triton.__file__), "backends", "nvidia", "bin", "ptxas-blackwell")
REGISTERS_PER_SM = 65536
FPS_SIG = {"xyz_ptr": "*fp32", "lens_ptr": "*i64", "starts_ptr": "*i64", "scratch_ptr": "*fp32", "out_ptr": "*i64",
           "N": "i32", "npoint": "i32", "RESIDENT": "constexpr", "BLOCK": "constexpr", "RELOAD": "constexpr"}
SELECT_SIG = {"q_ptr": "*fp32", "qt_ptr": "*i64", "qlen_ptr": "*i64", "p_ptr": "*fp32", "pt_ptr": "*i64", "plen_ptr": "*i64",
              "r2_ptr": "*fp32", "out_idx_ptr": "*i64", "out_cnt_ptr": "*i64", "M": "i32", "N": "i32", "Q": "i32", "R": "i32",
              "K": "i32", "BALL": "constexpr", "NEAREST": "constexpr", "MULTI": "constexpr", "KP": "constexpr",
              "BLOCK": "constexpr"}
MODES = {"ball nearest": (True, True, False), "ball first": (True, False, False), "ball nearest per frame": (True, True, True),
         "ball first per frame": (True, False, True), "knn": (False, True, False)}


def configurations(all_blocks: bool = False, select_k: tuple[int, ...] = tuple(1 << e for e in range(8))) -> list[dict]:
    """Every launch of the dispatch (see the module doc), from its own launch rules (the
    selection kernel for the neighbour counts ``select_k``)."""
    out = []
    for resident, reload, block, warps in sorted({TK.fps_launch(1 << e) for e in range(0, 16)}, key=lambda c: (c[2], c[0])):
        kind = "streamed" if not resident else ("distances resident" if reload else "resident")
        out.append({"kernel": "fps", "what": f"{kind}, block {block}",
                    "consts": {"RESIDENT": resident, "RELOAD": reload, "BLOCK": block}, "warps": warps})
    sizes = [1 << e for e in range(0, 9)] if all_blocks else [256]
    for mode, (ball, nearest, multi) in MODES.items():
        seen = set()
        for k in select_k:
            for n in sizes:
                kp, block, warps = TK.select_launch(k, n)
                if (kp, block) in seen:
                    continue
                seen.add((kp, block))
                out.append({"kernel": "select", "what": f"{mode}, k {kp}, block {block}", "warps": warps,
                            "consts": {"BALL": ball, "NEAREST": nearest, "MULTI": multi, "KP": kp, "BLOCK": block}})
    return out


def compile_stats(cfg: dict, cc: int) -> dict:
    fn, sig = (TK._fps_kernel, FPS_SIG) if cfg["kernel"] == "fps" else (TK._select_kernel, SELECT_SIG)
    k = triton.compile(ASTSource(fn=fn, signature=sig, constexprs=cfg["consts"]), target=GPUTarget("cuda", cc, 32),
                       options={"num_warps": cfg["warps"], **TK._LAUNCH})
    with tempfile.TemporaryDirectory() as d:
        ptx = os.path.join(d, "k.ptx")
        with open(ptx, "w") as f:
            f.write(k.asm["ptx"])
        arch = f"sm_{cc}a" if cc >= 90 else f"sm_{cc}"
        r = subprocess.run([PTXAS, "-v", f"--gpu-name={arch}", ptx, "-o", os.path.join(d, "k.cubin")],
                           capture_output=True, text=True, check=True)
    text = r.stdout + r.stderr
    regs = int(re.search(r"Used (\d+) registers", text).group(1))
    spill = re.search(r"(\d+) bytes spill stores, (\d+) bytes spill loads", text)
    threads = 32 * cfg["warps"]
    return {"arch": f"sm_{cc}", "kernel": cfg["kernel"], "what": cfg["what"], "warps": cfg["warps"], "registers": regs,
            "spill_stores": int(spill.group(1)), "spill_loads": int(spill.group(2)), "shared_bytes": int(k.metadata.shared),
            "blocks_per_sm_by_registers": REGISTERS_PER_SM // (regs * threads)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arch", type=int, nargs="+", default=[80, 89, 90], help="compute capabilities (default 80 89 90)")
    ap.add_argument("--json", action="store_true", help="one JSON object per configuration")
    ap.add_argument("--all-blocks", action="store_true", help="also the selection blocks of clouds under 256 points")
    ap.add_argument("--select-k", type=int, nargs="*", default=[1 << e for e in range(8)],
                    help="neighbour counts of the selection kernel (default 1 2 4 .. 128; none: FPS only)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = [compile_stats(c, cc) for cc in args.arch for c in configurations(args.all_blocks, tuple(args.select_k))]
    if args.json:
        for r in rows:
            print(json.dumps(r))
        return 0
    print(f"triton {triton.__version__}, {os.path.basename(PTXAS)}; {time.perf_counter() - t0:.0f} s to compile {len(rows)}\n")
    print("| arch | kernel | configuration | warps | registers | spill stores / loads (bytes) | shared (bytes) | blocks / SM by registers |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['arch']} | {r['kernel']} | {r['what']} | {r['warps']} | {r['registers']} | {r['spill_stores']} / "
              f"{r['spill_loads']} | {r['shared_bytes']:,} | {r['blocks_per_sm_by_registers']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
