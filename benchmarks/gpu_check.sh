#!/usr/bin/env bash
# The GPU checks, as one prepared script: exactness of the Triton kernels on the real compiler,
# the ops table (Triton vs pure torch vs PyTorch3D / torch-cluster where installed) and
# MeteorNet-seg-m's runtime grid beside the paper's GTX 1080 Ti figures, with the share of a
# training step spent in GPU kernels.
#
#   bash benchmarks/gpu_check.sh [OUT_DIR]          # on a machine with a CUDA GPU (pip install -e ".[gpu]")
#   bash benchmarks/gpu_check.sh --rehearsal [OUT]  # the same on CPU under Triton's interpreter, tiny sizes
#
# Goals it reports against: FPS 16,384 -> 2,048 under 1 ms on an H100; MeteorNet-seg-m at 2 frames,
# batch 1, >= 120 seq/s (15x the paper's 8.0); a training step GPU-bound (kernel share near 100 %).
set -euo pipefail
cd "$(dirname "$0")/.."
rehearsal=0
if [ "${1:-}" = "--rehearsal" ]; then rehearsal=1; shift; fi
out="${1:-${OUT:-gpu-check}}"
mkdir -p "$out"
if [ "$rehearsal" = 1 ]; then
  export TRITON_INTERPRET=1 METEORNET_OPS_BACKEND=triton
  dev=cpu; ops_args=(--triton-rehearsal)
  model_args=(--points 32 --npoints 8,4,2,1 --batches 1 --frames 1)
else
  dev=cuda; ops_args=(--device cuda)
  model_args=(--batches 1,2,4 --frames 1,2,3,4 --bf16 --profile-train)
fi
python - "$dev" "$rehearsal" <<'PY' | tee "$out/exactness.txt"
import sys, torch
from meteornet import ops
dev, tiny = torch.device(sys.argv[1]), sys.argv[2] == "1"
g = torch.Generator().manual_seed(0)
sizes = [(1, 64, 8, 8)] if tiny else [(1, 16384, 2048, 32), (8, 2048, 256, 32), (2, 20000, 512, 64)]
bad = 0
for B, N, S, K in sizes:
    for grid in (False, True):
        p = torch.rand(B, N, 3, generator=g)
        if grid:  # ties: coordinates on a coarse lattice
            p = (p * 8).floor() / 8
        t = torch.randint(0, 3, (B, N), generator=g)
        c = ops.gather(p, ops.farthest_point_sample(p, S))
        ct = ops.gather(t, ops.farthest_point_sample(p, S))
        pd, cd, td, ctd = p.to(dev), c.to(dev), t.to(dev), ct.to(dev)
        r = 2.5 * (1.0 / N) ** (1 / 3)
        checks = {
            "fps": (ops.farthest_point_sample(pd, S, backend="triton"), ops.farthest_point_sample(p, S)),
            "fps first": (ops.farthest_point_sample(pd, S, start="first", backend="triton"), ops.farthest_point_sample(p, S, start="first")),
            "ball": (ops.ball_query(cd, pd, r, K, backend="triton"), ops.ball_query(c, p, r, K)),
            "ball first": (ops.ball_query(cd, pd, r, K, mode="first", backend="triton"), ops.ball_query(c, p, r, K, mode="first")),
            "st ball": (ops.spatiotemporal_ball_query(cd, pd, [r, 1.1 * r], K, query_time=ctd, point_time=td, backend="triton"),
                        ops.spatiotemporal_ball_query(c, p, [r, 1.1 * r], K, query_time=ct, point_time=t)),
            "knn": (ops.knn(pd, cd, 3, backend="triton"), ops.knn(p, c, 3)),
        }
        for name, (got, want) in checks.items():
            got = got if isinstance(got, torch.Tensor) else tuple(got)
            want = want if isinstance(want, torch.Tensor) else tuple(want)
            if isinstance(got, torch.Tensor):
                same = torch.equal(got.cpu(), want)
            else:  # idx and count exact; distances to float32 rounding of the same formula
                same = torch.equal(got[1].cpu(), want[1]) and torch.equal(got[2].cpu(), want[2]) if len(got) == 3 else torch.equal(got[1].cpu(), want[1])
            bad += not same
            print(f"B={B} N={N} S={S} K={K} grid={grid} {name}: {'identical to the CPU kernels' if same else 'DIFFERS'}")
print("all identical" if not bad else f"{bad} DIFFER")
sys.exit(1 if bad else 0)
PY
if [ "$rehearsal" = 0 ]; then  # FPS at 16,384 points: the dispatch's kernel beside the one that spills
python - <<'PY' | tee "$out/fps16k.txt"
import statistics, torch
from meteornet import ops
from meteornet.ops import _triton_kernels as TK
p = torch.rand(1, 16384, 3, generator=torch.Generator().manual_seed(0)).cuda()
ref = None
for label, cmax in (("coordinates read each iteration (the dispatch)", TK.FPS_COORDS_RESIDENT_MAX),
                    ("coordinates in registers (spills 152-164 B)", 16384)):
    TK.FPS_COORDS_RESIDENT_MAX = cmax
    out = ops.farthest_point_sample(p, 2048, backend="triton")
    ref = out if ref is None else ref
    ms = []
    for _ in range(20):
        a, b = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        a.record(); ops.farthest_point_sample(p, 2048, backend="triton"); b.record(); torch.cuda.synchronize()
        ms.append(a.elapsed_time(b))
    print(f"FPS 16,384 -> 2,048, {label}: median {statistics.median(ms):.3f} ms over 20; "
          f"{'same samples' if torch.equal(out, ref) else 'SAMPLES DIFFER'}")
PY
fi
python benchmarks/bench_ops.py "${ops_args[@]}" --markdown "$out/ops.md"
python benchmarks/bench_models.py --device "$dev" "${model_args[@]}" | tee "$out/models.md"
echo "wrote $out/exactness.txt, $out/ops.md, $out/models.md (and $out/fps16k.txt on a GPU)"
