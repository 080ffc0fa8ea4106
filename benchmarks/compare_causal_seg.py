"""The causal MeteorNet-seg beside the joint-sampling one, trained with the same budget, on the
embedded segmentation data: test mIoU / mAcc over seeds (mean and spread), and the streams of
the causal network checked against recomputation on the test scenes (as longer sequences).

    python benchmarks/compare_causal_seg.py [--out runs/causal-vs-joint] [--seeds 0 1 2]
                                            [--markdown results/seg-causal.md]

Trains ``seg-synthetic-quick`` (joint sampling, the paper's network) and
``seg-synthetic-causal-quick`` (``model.causal: true``) once per seed with ``meteornet train``
(a run folder whose ``eval.json`` exists is not trained again), evaluates each best checkpoint
on the test split, and streams the test scenes of the causal runs (generated as sequences of
``--frames-per-sequence`` frames) frame by frame through ``meteornet.stream.Stream``: the
newest frame's labels of every window must equal those of the network run on the window.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

import torch

PRESETS = {"joint (seg-synthetic-quick)": "seg-synthetic-quick", "causal (seg-synthetic-causal-quick)": "seg-synthetic-causal-quick"}


def _run(preset: str, seed: int, out: Path) -> dict:
    folder = out / f"{preset}-s{seed}"
    metrics = folder / "eval.json"
    if not metrics.exists():
        cli = [sys.executable, "-m", "meteornet"]
        subprocess.run([*cli, "train", "--preset", preset, "--out", str(folder), f"seed={seed}", "log.progress=never"],
                       check=True)
        subprocess.run([*cli, "eval", "--checkpoint", str(folder / "best.pt"), "--split", "test", "--output", str(metrics)],
                       check=True)
    return json.loads(metrics.read_text())


def _stream_check(checkpoint: Path, frames: int) -> tuple[int, int, float]:
    """The test scenes generated as sequences of ``frames`` frames, streamed: (windows, windows
    whose newest-frame labels differ from the network run on the window, mIoU % of the newest
    frame of every window). A joint-sampling network's stream recomputes every window, so its
    newest-frame labels are the recomputed ones."""
    import dataclasses

    from meteornet.data.registry import build_dataset
    from meteornet.engine.run import load_run
    from meteornet.metrics.segmentation import segmentation_scores
    from meteornet.stream import Stream

    run = load_run(checkpoint)
    model, T = run.model.eval(), run.model.num_frames
    data = dataclasses.replace(run.rc.data, cache="none", params={**run.rc.data.params, "num_frames": frames})
    ds = build_dataset(data, "test", frames)
    windows = bad = 0
    pred, truth = [], []
    for i in range(len(ds)):
        item = ds[i]
        pts = torch.as_tensor(item["points"])  # (frames, N, 3), oldest first
        s = Stream(model) if model.causal else None
        for t in range(T - 1, frames):
            with torch.no_grad():
                full = model(pts[t - T + 1:t + 1].unsqueeze(0))[0, -1].argmax(-1)
            if s is not None:
                if t == T - 1:
                    for u in range(T - 1):
                        s.push(pts[u])
                got = s.push(pts[t]).labels
                bad += int(not torch.equal(got, full))
            windows += 1
            pred.append(full)
            truth.append(torch.as_tensor(item["labels"][t]))
    sc = segmentation_scores(torch.cat(pred), torch.cat(truth), run.task.num_classes, run.task.ignore_index)
    return windows, bad, 100 * sc.miou


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("runs/causal-vs-joint"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--markdown", type=Path, help="also write the table to this file")
    ap.add_argument("--frames-per-sequence", type=int, default=6, help="length of the streamed test sequences")
    args = ap.parse_args(argv)
    rows, lines = {}, []
    for label, preset in PRESETS.items():
        rows[label] = [_run(preset, seed, args.out) for seed in args.seeds]
    streamed = {label: [_stream_check(args.out / f"{preset}-s{seed}" / "best.pt", args.frames_per_sequence)
                        for seed in args.seeds] for label, preset in PRESETS.items()}
    key = lambda m, k: 100 * float(m[k] if k in m else m["metrics"][k])  # noqa: E731
    sd = lambda v: statistics.stdev(v) if len(v) > 1 else 0.0  # noqa: E731
    ms = lambda v: f"{statistics.mean(v):.1f} ({sd(v):.1f})"  # noqa: E731
    w = streamed[next(iter(PRESETS))][0][0]
    lines.append(f"seeds {', '.join(map(str, args.seeds))}; the embedded synthetic_seg data; the presets' budget (8 "
                 "epochs); mean (spread = sample standard deviation over seeds). Test split: the newest frame of each of the "
                 f"48 test samples (the task's metric). Newest frame: the test scenes as {args.frames_per_sequence}-frame sequences, the "
                 f"newest frame of each of their {w} windows (what a stream outputs)")
    lines.append("")
    lines.append("| network | test mIoU % per seed | test mIoU % | test mAcc % | newest-frame mIoU % per seed | "
                 "newest-frame mIoU % |")
    lines.append("|---|---|---|---|---|---|")
    means = {}
    for label, mets in rows.items():
        miou = [key(m, "miou") for m in mets]
        macc = [key(m, "macc") for m in mets]
        newest = [r[2] for r in streamed[label]]
        means[label] = (statistics.mean(miou), statistics.mean(newest))
        lines.append(f"| {label} | {' / '.join(f'{v:.1f}' for v in miou)} | {ms(miou)} | {ms(macc)} | "
                     f"{' / '.join(f'{v:.1f}' for v in newest)} | {ms(newest)} |")
    (a1, a2), (b1, b2) = means.values()
    lines.append("")
    lines.append(f"causal - joint: {b1 - a1:+.1f} test mIoU points, {b2 - a2:+.1f} newest-frame mIoU points")
    for seed, (w, bad, _) in zip(args.seeds, streamed[list(PRESETS)[1]]):
        lines.append(f"causal, seed {seed}: {w} windows streamed; newest-frame labels that differ from recomputation: {bad}")
    text = "\n".join(lines)
    print(text)
    if args.markdown:
        args.markdown.write_text("# The causal MeteorNet-seg beside the joint-sampling one\n\nMade by `python "
                                 "benchmarks/compare_causal_seg.py`.\n\n" + text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
