"""Accuracy of the streaming fast mode beside exact, on the embedded segmentation data.

    python benchmarks/eval_stream_fast.py CHECKPOINT [--frames-per-sequence 6]

CHECKPOINT: a MeteorNet-seg run on ``synthetic_seg`` (e.g. ``meteornet train --preset
seg-synthetic-quick``). The test scenes are generated as longer sequences (the run's data
options with ``--frames-per-sequence`` frames) and streamed frame by frame through
``Stream(mode="exact")`` and ``Stream(mode="fast")``; every full window's newest frame is
scored (mIoU, mAcc over the windows), and the per-push latency is reported (medians).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time

import torch

from meteornet.data.registry import build_dataset
from meteornet.engine.run import load_run
from meteornet.metrics.segmentation import segmentation_scores
from meteornet.stream import Stream


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--frames-per-sequence", type=int, default=6)
    args = ap.parse_args(argv)
    run = load_run(args.checkpoint)
    model, L = run.model, args.frames_per_sequence
    if run.rc.data.name != "synthetic_seg":
        raise SystemExit(f"{args.checkpoint} was trained on {run.rc.data.name}; this evaluation generates synthetic_seg scenes")
    data = dataclasses.replace(run.rc.data, cache="none", params={**run.rc.data.params, "num_frames": L})
    ds = build_dataset(data, "test", L)
    pred = {"exact": [], "fast": []}
    secs = {"exact": [], "fast": []}
    truth = []
    for i in range(len(ds)):
        item = ds[i]
        streams = {k: Stream(model, mode=k) for k in pred}
        for t in range(L):
            outs = {}
            for k, s in streams.items():
                t0 = time.perf_counter()
                outs[k] = s.push(item["points"][t], features=item["features"][t] if "features" in item else None)
                secs[k].append(time.perf_counter() - t0)
            if outs["exact"] is None:
                continue
            for k in pred:
                pred[k].append(outs[k].labels)
            truth.append(item["labels"][t])
    C = run.task.num_classes
    print(f"{args.checkpoint}: {len(ds)} test sequences of {L} frames, {len(truth)} windows of {model.num_frames} frames, "
          f"{item['points'].shape[1]} points per frame")
    print()
    print("| mode | mIoU % | mAcc % | ms per push (median) |")
    print("|---|---|---|---|")
    for k in pred:
        sc = segmentation_scores(torch.cat(pred[k]), torch.cat(truth), C, run.task.ignore_index)
        print(f"| {k} | {100 * sc.miou:.1f} | {100 * sc.macc:.1f} | {1e3 * statistics.median(secs[k]):.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
