"""What the CPU and GPU benchmarks share: a row of timings, the round-robin runner, the table,
the slab cloud they time on, and the writing of the tables."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

R = 0.0458  # a ball of this radius holds ~30 of the slab's points on average



@dataclass
class Row:
    name: str
    semantics: str
    fn: Callable[[], object]
    peer: bool = False
    check: Callable[[object], str] | None = None
    slow: bool = False  # timed on its own after the others (its memory traffic disturbs them)
    times: list[float] = field(default_factory=list)
    status: str = ""


def _optional(module: str):
    try:
        return __import__(module, fromlist=["_"])
    except Exception:  # noqa: BLE001 - any import failure means "not available"
        return None


def run_group(rows: list[Row], repeats: int, min_seconds: float) -> None:
    for r in rows:  # warm-up (JIT, caches) and correctness
        out = r.fn()
        r.status = r.check(out) if r.check else ""
    fast = [r for r in rows if not r.slow]
    t_end = time.perf_counter() + min_seconds
    i = 0
    while i < repeats or time.perf_counter() < t_end:
        for r in fast:
            t0 = time.perf_counter()
            r.fn()
            r.times.append(time.perf_counter() - t0)
        i += 1
        if i >= 200:
            break
    for r in rows:
        if r.slow:
            for _ in range(3):
                t0 = time.perf_counter()
                r.fn()
                r.times.append(time.perf_counter() - t0)


def render(title: str, rows: list[Row]) -> str:
    peers = [statistics.median(r.times) for r in rows if r.peer]
    best_peer = min(peers) if peers else None
    lines = [f"**{title}**", "", "| implementation | semantics | median ms | ratio to fastest peer | result |", "|---|---|---:|---:|---|"]
    for r in rows:
        med = statistics.median(r.times) * 1e3
        name = r.name + (" (timed apart, 3 calls)" if r.slow else "")
        ratio = f"{med / (best_peer * 1e3):.2f}" if best_peer else "-"
        lines.append(f"| {name} | {r.semantics} | {med:.2f} | {ratio} | {r.status} |")
    return "\n".join(lines)


def _slab(gen: torch.Generator, n: int) -> torch.Tensor:
    return torch.rand(1, n, 3, generator=gen) * torch.tensor([1.0, 1.0, 0.2])


def write_tables(markdown: str | None, tables: list[str]) -> None:
    if markdown:
        from pathlib import Path

        path = Path(markdown)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text("\n\n".join(tables) + "\n")
        tmp.replace(path)
