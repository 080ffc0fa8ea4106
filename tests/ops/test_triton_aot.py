"""The Triton kernels compiled ahead of time for real NVIDIA GPUs (sm_80, sm_89, sm_90) on a
machine without one: Triton's compiler, then the ``ptxas`` of its wheel with ``-v``. Every
configuration must compile, and none may spill registers to local memory
(docs/ops.md, "The Triton kernels on real GPUs")."""

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

# found, not imported: triton reads TRITON_INTERPRET when it is imported, and the interpreter
# tests (test_triton_kernels.py) set it before they import it in this process
SPEC = importlib.util.find_spec("triton")
pytestmark = [pytest.mark.slow,  # compiles some 40 kernels (a minute on 2 cores)
              pytest.mark.skipif(SPEC is None, reason="triton is not installed (the [gpu] extra)")]
PTXAS = Path(SPEC.origin).parent / "backends" / "nvidia" / "bin" / "ptxas-blackwell" if SPEC else Path("-")
SCRIPT = Path(__file__).parents[2] / "benchmarks" / "triton_registers.py"


def _compile(*args):
    env = {k: v for k, v in os.environ.items() if k != "TRITON_INTERPRET"}
    r = subprocess.run([sys.executable, str(SCRIPT), "--json", *args], capture_output=True, text=True, env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    return [json.loads(line) for line in r.stdout.splitlines()]


@pytest.mark.skipif(not PTXAS.exists(), reason="this triton wheel carries no ptxas-blackwell")
def test_every_kernel_configuration_compiles_for_real_gpus_without_spilling():
    # FPS at every block the dispatch launches on three GPU generations; the selection kernel
    # in every mode at 64 neighbours (the largest the networks use; benchmarks/triton_registers.py
    # lists k = 1 .. 128, all of them without a spill)
    rows = _compile("--arch", "80", "89", "90", "--select-k") + _compile("--arch", "90", "--select-k", "64")
    fps_blocks = {r["what"] for r in rows if r["kernel"] == "fps"}
    assert fps_blocks == ({f"resident, block {1 << e}" for e in range(4, 14)} | {"distances resident, block 16384"}
                          | {"streamed, block 1024"})
    assert len([r for r in rows if r["kernel"] == "select"]) == 5
    spilled = {(r["arch"], r["kernel"], r["what"]) for r in rows if r["spill_stores"] or r["spill_loads"]}
    assert not spilled, sorted(spilled)
    for r in rows:
        threads = 32 * r["warps"]
        assert 0 < r["registers"] <= min(255, 65536 // threads), r  # a block of this size can launch
        assert r["shared_bytes"] <= 48 * 1024, r  # within the default shared memory of a block
