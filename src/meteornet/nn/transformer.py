"""The transformers of P4Transformer and PST-Transformer.

P4Transformer's (:class:`Transformer`; the released ``transformer.py``, after lucidrains/vit-pytorch)
is a pre-norm encoder: ``depth`` blocks of ``x + Attention(LayerNorm(x))`` then
``x + FeedForward(LayerNorm(x))``. The attention projects with ``to_qkv`` (no bias), runs
``softmax(q k^T / sqrt(dim_head)) v`` per head (``scaled_dot_product_attention``) and projects
back with ``to_out`` followed by a GELU, as released (no projection when ``heads == 1`` and
``dim_head == dim``); the feed-forward is ``Linear -> GELU -> Dropout -> Linear -> Dropout``.
PST-Transformer's (:class:`PSTTransformer`) adds each token's attention-weighted displacement to
its attention output (:class:`PSTAttention`)."""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int, dim_head: int, dropout: float = 0.0) -> None:
        super().__init__()
        inner = heads * dim_head
        self.heads, self.dim_head = heads, dim_head
        self.to_qkv = nn.Linear(dim, 3 * inner, bias=False)
        project = not (heads == 1 and dim_head == dim)
        self.to_out = nn.Sequential(nn.Linear(inner, dim), nn.GELU(), nn.Dropout(dropout)) if project else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        B, n, _ = x.shape
        q, k, v = self.to_qkv(x).reshape(B, n, 3, self.heads, self.dim_head).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, k, v)  # (B, heads, n, dim_head); scale 1/sqrt(dim_head)
        return self.to_out(out.transpose(1, 2).reshape(B, n, self.heads * self.dim_head))


class TransformerBlock(nn.Module):
    def __init__(self, dim: int, heads: int, dim_head: int, mlp_dim: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.attn_norm = nn.LayerNorm(dim)
        self.attn = Attention(dim, heads, dim_head)  # (released: the attention's dropout is always 0)
        self.ff_norm = nn.LayerNorm(dim)
        self.ff = nn.Sequential(nn.Linear(dim, mlp_dim), nn.GELU(), nn.Dropout(dropout), nn.Linear(mlp_dim, dim),
                                nn.Dropout(dropout))

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.attn(self.attn_norm(x))
        return x + self.ff(self.ff_norm(x))


class Transformer(nn.Module):
    """``(B, n, dim) -> (B, n, dim)``."""

    def __init__(self, dim: int, depth: int, heads: int, dim_head: int, mlp_dim: int, dropout: float = 0.0) -> None:
        super().__init__()
        if min(dim, depth, heads, dim_head, mlp_dim) < 1:
            raise ValueError(f"the transformer needs dim, depth, heads, dim_head, mlp_dim >= 1, got "
                             f"{dim}, {depth}, {heads}, {dim_head}, {mlp_dim}")
        self.layers = nn.ModuleList(TransformerBlock(dim, heads, dim_head, mlp_dim, dropout) for _ in range(depth))

    def forward(self, x: Tensor) -> Tensor:
        for block in self.layers:
            x = block(x)
        return x


def released_transformer_key(key: str) -> str:
    """A key of the released ``Transformer``'s state dict (under ``layers.{i}.``) as this
    module names it: ``0.fn.norm`` -> ``attn_norm``, ``0.fn.fn.to_qkv`` -> ``attn.to_qkv``,
    ``0.fn.fn.to_out`` -> ``attn.to_out``, ``1.fn.norm`` -> ``ff_norm``, ``1.fn.fn.net`` -> ``ff``."""
    for old, new in (("0.fn.norm.", "attn_norm."), ("0.fn.fn.", "attn."), ("1.fn.norm.", "ff_norm."),
                     ("1.fn.fn.net.", "ff.")):
        if key.startswith(old):
            return new + key[len(old):]
    raise KeyError(f"not a key of the released transformer block: {key!r}")


class PSTAttention(nn.Module):
    """PST-Transformer's attention (hehefan/PST-Transformer ``modules/transformer_v1.py``): on
    ``LayerNorm(x)``, the heads' ``softmax(q k^T / sqrt(dim_head)) v`` plus ``spatial_op`` of the
    attention-weighted displacement ``sum_j a_ij (p_j - p_i)`` of each token's anchor ``p`` (3-D),
    then ``to_out`` (Linear, GELU) and the residual. The weighted displacement is computed as
    ``a P - p_i`` (the rows of ``a`` sum to 1), never as the ``m x m x 3`` block the released code
    builds; the same numbers up to rounding."""

    def __init__(self, dim: int, heads: int, dim_head: int, dropout: float = 0.0) -> None:
        super().__init__()
        inner = heads * dim_head
        self.heads, self.dim_head, self.scale = heads, dim_head, dim_head ** -0.5
        self.norm = nn.LayerNorm(dim)
        self.to_qkv = nn.Linear(dim, 3 * inner, bias=False)
        self.spatial_op = nn.Linear(3, dim_head, bias=False)
        project = not (heads == 1 and dim_head == dim)
        self.to_out = nn.Sequential(nn.Linear(inner, dim), nn.GELU(), nn.Dropout(dropout)) if project else nn.Identity()

    def forward(self, xyz: Tensor, x: Tensor) -> Tensor:
        """``xyz (B, m, 3)``, ``x (B, m, dim)`` -> ``(B, m, dim)``."""
        B, m, _ = x.shape
        q, k, v = self.to_qkv(self.norm(x)).reshape(B, m, 3, self.heads, self.dim_head).permute(2, 0, 3, 1, 4)
        attn = ((q @ k.transpose(-1, -2)) * self.scale).softmax(dim=-1)  # (B, h, m, m)
        moved = attn @ xyz.unsqueeze(1) - xyz.unsqueeze(1)  # (B, h, m, 3): sum_j a_ij (p_j - p_i)
        out = attn @ v + self.spatial_op(moved)
        return self.to_out(out.transpose(1, 2).reshape(B, m, self.heads * self.dim_head)) + x


class PSTTransformer(nn.Module):
    """``depth`` blocks of :class:`PSTAttention` then a residual feed-forward
    ``x + (LayerNorm -> Linear -> GELU -> Dropout -> Linear -> Dropout)(x)``: ``(xyz (B, m, 3),
    x (B, m, dim)) -> (B, m, dim)``."""

    def __init__(self, dim: int, depth: int, heads: int, dim_head: int, mlp_dim: int, dropout: float = 0.0) -> None:
        super().__init__()
        if min(dim, depth, heads, dim_head, mlp_dim) < 1:
            raise ValueError(f"the transformer needs dim, depth, heads, dim_head, mlp_dim >= 1, got "
                             f"{dim}, {depth}, {heads}, {dim_head}, {mlp_dim}")
        self.layers = nn.ModuleList(nn.ModuleList([
            PSTAttention(dim, heads, dim_head, dropout),
            nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, mlp_dim), nn.GELU(), nn.Dropout(dropout), nn.Linear(mlp_dim, dim),
                          nn.Dropout(dropout))]) for _ in range(depth))

    def forward(self, xyz: Tensor, x: Tensor) -> Tensor:
        for attn, ff in self.layers:
            x = attn(xyz, x)
            x = ff(x) + x
        return x
