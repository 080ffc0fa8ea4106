"""The fused oneDNN path of the shared MLPs on whatever CPU runs the tests, and on an AVX2 one.

oneDNN picks its kernels for the ISA it finds at run time; ``ONEDNN_MAX_CPU_ISA=AVX2`` makes an
AVX-512 machine behave as an AVX2 one (no bfloat16 inner product there). Each case runs in a
subprocess because oneDNN reads that variable once per process. CI also runs every test marked
``isa`` a second time under ``ONEDNN_MAX_CPU_ISA=AVX2``."""

import json
import os
import subprocess
import sys

import pytest
import torch
import torch.nn.functional as F

from meteornet.nn import SharedMLP
from meteornet.nn.mlp import fused_linear_available, linear_act

pytestmark = pytest.mark.isa

PROBE = r"""
import json, torch
import torch.nn.functional as F
from meteornet.nn import SharedMLP
from meteornet.nn.mlp import fused_linear_available
torch.manual_seed(0)
mlp = SharedMLP(7, (16, 32)).eval()
for bn in mlp.layers:
    if isinstance(bn, torch.nn.BatchNorm1d):
        bn.running_mean.uniform_(-1, 1); bn.running_var.uniform_(0.5, 2)
x = torch.randn(6144, 7)
with torch.no_grad():
    f32 = mlp(x)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        b16 = mlp(x)
    ref = mlp.layers(x)  # eval-mode Sequential: Linear, BatchNorm, ReLU as separate modules
try:
    torch.ops.mkldnn._linear_pointwise(torch.ones(6144, 3, dtype=torch.bfloat16), torch.ones(8, 3, dtype=torch.bfloat16),
                                       torch.zeros(8, dtype=torch.bfloat16), "relu", [], "")
    native = True
except RuntimeError:
    native = False
print(json.dumps({"fused_f32": fused_linear_available(torch.float32), "fused_bf16": fused_linear_available(torch.bfloat16),
                  "native_bf16": native, "b16_dtype": str(b16.dtype), "f32_err": float((f32 - ref).abs().max()),
                  "b16_err": float((b16.float() - ref).abs().max()), "scale": float(ref.abs().max())}))
"""


def _probe(isa: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "ONEDNN_MAX_CPU_ISA"}
    if isa:
        env["ONEDNN_MAX_CPU_ISA"] = isa
    r = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.parametrize("isa", [None, "AVX2"], ids=["this-cpu", "avx2"])
def test_bf16_inference_runs_and_is_close_on_every_isa(isa):
    """The bfloat16 forward works whether or not oneDNN has a bfloat16 kernel here: the probe
    takes the fused path exactly where the op works on a full-size input, and falls back to
    plain PyTorch (emulated bfloat16) elsewhere; both agree with the float32 layers."""
    got = _probe(isa)
    assert got["fused_f32"] is True or not torch.backends.mkldnn.is_available()
    assert got["fused_bf16"] == got["native_bf16"]  # the tiny probe predicts the real call
    if isa == "AVX2":
        assert got["fused_bf16"] is False  # oneDNN has no bfloat16 inner product below AVX-512
    assert got["b16_dtype"] == "torch.bfloat16"
    assert got["f32_err"] < 1e-4 * max(1.0, got["scale"])
    assert got["b16_err"] < 0.05 * max(1.0, got["scale"])  # bfloat16 keeps 8 bits of mantissa


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize("relu", [False, True])
def test_linear_act_equals_linear_then_relu(dtype, relu, gen):
    x = torch.randn(300, 5, generator=gen)
    w = torch.randn(9, 5, generator=gen)
    b = torch.randn(9, generator=gen)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
        got = linear_act(x, w, b, relu)
        want = F.linear(x, w, b)
        want = torch.relu(want) if relu else want
    assert got.dtype == want.dtype == dtype
    tol = 1e-5 if dtype == torch.float32 else 3e-2
    torch.testing.assert_close(got.float(), want.float(), rtol=tol, atol=tol * float(want.abs().max()))


def test_the_probe_is_cached_per_dtype():
    assert fused_linear_available(torch.float64) is False  # no fused kernel asked for other dtypes
    a = fused_linear_available(torch.bfloat16)
    assert fused_linear_available(torch.bfloat16) is a


def test_shared_mlp_eval_equals_its_layers(gen):
    mlp = SharedMLP(4, (8, 8)).eval()
    x = torch.randn(50, 4, generator=gen)
    with torch.no_grad():
        torch.testing.assert_close(mlp(x), mlp.layers(x), rtol=1e-5, atol=1e-5)
