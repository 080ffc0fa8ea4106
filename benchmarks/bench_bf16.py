"""bfloat16 inference on this CPU, and on it as an AVX2 CPU, beside float32.

    python benchmarks/bench_bf16.py [--model meteornet_seg_m] [--frames 2] [--points 8192] [--repeat 5]

oneDNN has a bfloat16 inner product only with AVX-512 (or AMX); elsewhere (an AVX2 CPU, or any
CPU under ``ONEDNN_MAX_CPU_ISA=AVX2``) the shared MLPs' fused path is off for bfloat16 and
autocast runs plain PyTorch in emulated bfloat16. Each ISA setting runs in its own process (oneDNN
reads the variable once), float32 and bfloat16 forwards alternating; the table gives the medians,
their ratio and the largest change of the logits.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = r"""
import json, statistics, sys, time, torch
from meteornet.models import create_model
from meteornet.nn.mlp import fused_linear_available
name, T, N, R = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
torch.manual_seed(0)
m = create_model(name, num_frames=T).eval()
g = torch.Generator().manual_seed(0)
pts = torch.rand(1, T, N, 3, generator=g) * 40
feats = torch.rand(1, T, N, int(getattr(m, "in_channels", 0) or 0), generator=g)
def run(bf):
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf):
        return (m(pts, feats) if feats.shape[-1] else m(pts)).float()
a, b = run(False), run(True)  # warm-up, and the outputs compared
t = {False: [], True: []}
for _ in range(R):
    for bf in (False, True):
        t0 = time.perf_counter(); run(bf); t[bf].append(time.perf_counter() - t0)
print(json.dumps({"capability": torch.backends.cpu.get_cpu_capability(), "fused_bf16": fused_linear_available(torch.bfloat16),
                  "f32_ms": 1e3 * statistics.median(t[False]), "bf16_ms": 1e3 * statistics.median(t[True]),
                  "max_change": float((a - b).abs().max()), "scale": float(a.abs().max())}))
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="meteornet_seg_m")
    ap.add_argument("--frames", type=int, default=2)
    ap.add_argument("--points", type=int, default=8192)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    rows = []
    for label, env in (("this CPU", {}), ("as AVX2 (ONEDNN_MAX_CPU_ISA=AVX2)", {"ONEDNN_MAX_CPU_ISA": "AVX2"})):
        e = {k: v for k, v in os.environ.items() if k != "ONEDNN_MAX_CPU_ISA"}
        e.update(env)
        r = subprocess.run([sys.executable, "-c", CHILD, args.model, str(args.frames), str(args.points), str(args.repeat)],
                           capture_output=True, text=True, env=e, check=True)
        rows.append((label, json.loads(r.stdout.strip().splitlines()[-1])))
    print(f"{args.model}, {args.frames} x {args.points} points, batch 1, forward, median of {args.repeat}\n")
    print("| CPU | ATen | fused bf16 | float32 ms | bfloat16 ms | bf16 / f32 | max logit change |")
    print("|---|---|---|---|---|---|---|")
    for label, d in rows:
        print(f"| {label} | {d['capability']} | {'yes' if d['fused_bf16'] else 'no (emulated)'} | {d['f32_ms']:.1f} | "
              f"{d['bf16_ms']:.1f} | {d['bf16_ms'] / d['f32_ms']:.2f}x | {d['max_change']:.2e} (of {d['scale']:.2f}) |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
