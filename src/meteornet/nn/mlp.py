"""Shared MLPs on channels-last tensors."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def _autocast_cpu_dtype() -> torch.dtype | None:
    try:
        on = torch.is_autocast_enabled("cpu")
        return torch.get_autocast_dtype("cpu") if on else None
    except TypeError:  # torch < 2.4
        return torch.get_autocast_cpu_dtype() if torch.is_autocast_cpu_enabled() else None


def _probe_fused_linear(dtype: torch.dtype) -> bool:
    """Whether oneDNN's fused linear + ReLU runs, and is right, for ``dtype`` on this CPU.

    oneDNN builds its inner-product primitive for the ISA it finds at run time: bfloat16 needs
    AVX-512 (native or emulated with AVX512_CORE) or AMX, so on an AVX2-only CPU (or under
    ``ONEDNN_MAX_CPU_ISA=AVX2``) the op raises "could not create a primitive descriptor" for
    bfloat16 while float32 works. A tiny call of that dtype tells."""
    try:
        x = torch.ones(2, 3, dtype=dtype)
        y = torch.ops.mkldnn._linear_pointwise(x, torch.ones(4, 3, dtype=dtype), torch.zeros(4, dtype=dtype),
                                               "relu", [], "")
        return bool(torch.equal(y.float(), torch.full((2, 4), 3.0)))
    except Exception:  # noqa: BLE001 - no oneDNN in this build, or no kernel for this dtype on this ISA
        return False


_FUSED: dict[torch.dtype, bool] = {}


def fused_linear_available(dtype: torch.dtype) -> bool:
    """Whether :func:`linear_act` takes oneDNN's fused path for ``dtype`` on this CPU (probed
    once per dtype and process; float32 and bfloat16 only)."""
    if dtype not in (torch.float32, torch.bfloat16):
        return False
    if dtype not in _FUSED:
        _FUSED[dtype] = _probe_fused_linear(dtype)
    return _FUSED[dtype]


def linear_act(x: Tensor, weight: Tensor, bias: Tensor | None, relu: bool) -> Tensor:
    """``relu(x @ W.T + b)`` for inference. On CPU without autograd it runs oneDNN's fused
    linear + ReLU (1.7x faster in float32, 2.7x in bfloat16 than linear then relu_, at
    65536 x 32 -> 128 on an AVX-512 machine), honouring CPU autocast, where oneDNN has that
    kernel for the dtype on this CPU (:func:`fused_linear_available`: bfloat16 needs AVX-512
    or AMX); elsewhere plain PyTorch, which autocast runs in bfloat16 on any CPU."""
    # (a traced graph gets plain linear + relu: Inductor fuses them itself and has no
    # lowering of the oneDNN op for every input layout)
    if x.device.type == "cpu" and not torch.is_grad_enabled() and bias is not None and not torch.compiler.is_compiling():
        dt = _autocast_cpu_dtype() or x.dtype
        if fused_linear_available(dt):
            x, weight, bias = x.to(dt).contiguous(), weight.to(dt), bias.to(dt)
            return torch.ops.mkldnn._linear_pointwise(x, weight, bias, "relu" if relu else "none", [], "")
    y = F.linear(x, weight, bias)
    return torch.relu_(y) if relu else y


class SharedMLP(nn.Module):
    """The same MLP applied to every row: ``(..., C_in) -> (..., C_out)``.

    Each layer is ``Linear -> BatchNorm -> ReLU`` (the 1x1 convolutions of PointNet++ and
    MeteorNet). With ``bn=True`` the linear layers carry no bias (BatchNorm's shift
    replaces it) unless ``bias=True``; statistics are taken over all leading dimensions.

    Args:
        in_channels: ``C_in``.
        widths: output width of every layer; ``C_out = widths[-1]``.
        bn: BatchNorm after every linear layer.
        last_act: apply BatchNorm and ReLU after the last layer too.
        bias: a bias in every linear layer, also before BatchNorm (the released TensorFlow
            code's ``tf_util.conv2d``; it cancels in training mode and folds into BatchNorm's
            statistics). Default: only where no BatchNorm follows.
        eps: BatchNorm's epsilon (PyTorch's 1e-5; the released code's ``tf.contrib`` 1e-3).
    """

    def __init__(self, in_channels: int, widths: Sequence[int], *, bn: bool = True, last_act: bool = True,
                 bias: bool = False, eps: float = 1e-5) -> None:
        super().__init__()
        if in_channels < 1 or not widths or any(w < 1 for w in widths):
            raise ValueError(f"SharedMLP needs in_channels >= 1 and positive widths, got {in_channels}, {list(widths)}")
        self.in_channels = int(in_channels)
        self.out_channels = int(widths[-1])
        layers: list[nn.Module] = []
        c = in_channels
        for i, w in enumerate(widths):
            act = last_act or i < len(widths) - 1
            layers.append(nn.Linear(c, w, bias=bias or not (bn and act)))
            if act:
                if bn:
                    layers.append(nn.BatchNorm1d(w, eps=eps))
                layers.append(nn.ReLU(inplace=True))
            c = w
        self.layers = nn.Sequential(*layers)

    def forward(self, x: Tensor) -> Tensor:
        if x.shape[-1] != self.in_channels:
            raise ValueError(f"SharedMLP expects {self.in_channels} input channels, got shape {tuple(x.shape)}")
        lead = x.shape[:-1]
        x = x.reshape(-1, self.in_channels)
        if self.training:
            x = self.layers(x)
        else:
            for weight, bias, act in self._folded():
                x = linear_act(x, weight, bias, act)
        return x.reshape(*lead, self.out_channels)

    def first_linear(self) -> tuple[Tensor, Tensor | None]:
        """Weight ``(C1, C_in)`` and bias of the first linear layer as :meth:`rest`
        expects them: raw in training, with the first BatchNorm folded in at inference.

        Lets a caller evaluate the first layer by parts, ``x @ W.T = sum_k x_k @ W_k.T``
        over groups of input channels, e.g. projecting per-point features once per point
        before gathering them per neighbour (far fewer rows)."""
        if self.training:
            lin = self.layers[0]
            return lin.weight, lin.bias
        weight, bias, _ = self._folded()[0]
        return weight, bias

    def rest(self, h: Tensor) -> Tensor:
        """The MLP after its first linear layer: ``h (..., C1)`` is ``x @ W.T + b`` with
        ``(W, b) = first_linear()``; returns what ``forward(x)`` returns."""
        lead = h.shape[:-1]
        h = h.reshape(-1, h.shape[-1])
        if self.training:
            h = self.layers[1:](h)
        else:
            folded = self._folded()
            if folded[0][2]:
                h = torch.relu_(h) if not torch.is_grad_enabled() else torch.relu(h)
            for weight, bias, act in folded[1:]:
                h = linear_act(h, weight, bias, act)
        return h.reshape(*lead, self.out_channels)

    def _folded(self) -> list[tuple[Tensor, Tensor | None, bool]]:
        """Inference weights with every BatchNorm folded into its linear layer:
        ``W' = W * g / sqrt(v + eps)``, ``b' = beta - m * g / sqrt(v + eps)`` (exact in
        eval mode, where BN is affine). Saves the BN pass over every activation. Cached
        until a parameter or buffer changes (their version counters)."""
        # folded weights with autograd history are rebuilt per call; a traced graph folds them itself
        cacheable = not torch.is_grad_enabled() and not torch.compiler.is_compiling()
        if cacheable:
            key = tuple((id(t), t._version) for t in (*self.parameters(), *self.buffers()))
            cache = self.__dict__.get("_fold_cache")
            if cache is not None and cache[0] == key:
                return cache[1]
        out: list[tuple[Tensor, Tensor | None, bool]] = []
        mods = list(self.layers)
        i = 0
        while i < len(mods):
            lin = mods[i]
            weight, bias = lin.weight, lin.bias
            i += 1
            if i < len(mods) and isinstance(mods[i], nn.BatchNorm1d):
                bn = mods[i]
                scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
                weight = weight * scale.unsqueeze(1)
                shift = bn.bias - bn.running_mean * scale
                bias = shift if bias is None else shift + bias * scale
                i += 1
            act = i < len(mods) and isinstance(mods[i], nn.ReLU)
            i += act
            out.append((weight, bias, act))
        if cacheable:
            self.__dict__["_fold_cache"] = (key, out)
        return out


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """An inference copy of ``model``: in eval mode, with every :class:`SharedMLP`'s BatchNorm
    folded into the weights of its linear layer (``Linear -> ReLU`` layers only; what
    :meth:`SharedMLP._folded` computes per call, computed once). Gives eager's output; a traced
    graph of it (``torch.export``, ONNX, Inductor) holds no per-call weight arithmetic: a
    third fewer nodes in FlowNet3D's, half the tracing time. ``model`` itself is not changed."""
    import copy

    out = copy.deepcopy(model).eval()
    with torch.no_grad():
        for mod in out.modules():
            if isinstance(mod, SharedMLP):
                layers: list[nn.Module] = []
                for weight, bias, act in mod._folded():
                    lin = nn.Linear(weight.shape[1], weight.shape[0], bias=bias is not None,
                                    device=weight.device, dtype=weight.dtype)
                    lin.weight.copy_(weight)
                    if bias is not None:
                        lin.bias.copy_(bias)
                    layers.append(lin)
                    if act:
                        layers.append(nn.ReLU(inplace=True))
                mod.layers = nn.Sequential(*layers)
                mod.__dict__.pop("_fold_cache", None)
    return out


def masked_max(x: Tensor, mask: Tensor | None, dim: int) -> Tensor:
    """Max over ``dim`` of ``x (..., K, C)`` ignoring entries where ``mask (..., K)`` is
    False; an all-False row gives zeros."""
    if mask is None:
        return x.amax(dim=dim)
    m = mask.unsqueeze(-1)
    out = x.masked_fill(~m, float("-inf")).amax(dim=dim)
    return torch.where(m.any(dim=dim), out, torch.zeros_like(out))
