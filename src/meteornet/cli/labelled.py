"""``meteornet eval --labelled PATH``: a checkpoint scored on real labelled scans
(:mod:`meteornet.engine.real_eval`), the table printed beside zero flow (and the ego motion)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def evaluate_labelled(args: argparse.Namespace) -> int:
    from ..engine.extent import CLI_NAMES
    from ..engine.real_eval import evaluate_labelled as score
    from ..utils.atomic import atomic_write_text
    from ..utils.paths import output_file

    for opt, default in (("split", None), ("batch_size", None), ("data_root", None), ("bf16", False),
                         ("backward_flow", "given")):
        if getattr(args, opt) != default:
            raise ValueError(f"--{opt.replace('_', '-')} applies to the run's own dataset, not with --labelled")
    if args.output:
        output_file(args.output, "--output", (".json",))
    r = score(args.checkpoint, args.labelled, fmt=args.format, device=args.device, tiling=args.tiling,
              ignore_extent=args.ignore_extent, names=CLI_NAMES, refine=args.refine)
    if r["format"] == "semantickitti":
        return _segmentation(args, r)
    for run in r["runs"]:
        if run["note"]:
            print(f"meteornet eval: note: {run['note']}", file=sys.stderr)
        if run.get("refine") is not None:
            how = run["refine"]
            print(f"meteornet eval: refine: {how.static:,} points moved by the ego motion fitted on the scans "
                  f"({how.ego_translation:.3f} m), {how.grouped:,} in {how.groups} rigid group(s)", file=sys.stderr)
        if run["unscored"]:
            print(f"meteornet eval: note: {run['unscored']:,} points in {run['tiles_skipped']} tile(s) too sparse to run "
                  "(< 16 points) are scored with zero flow", file=sys.stderr)
    scans = r["scans"]
    print(f"{args.checkpoint} on {len(scans)} {r['format']} scan(s) ({', '.join(scans[:4])}{', ...' if len(scans) > 4 else ''})"
          + (": the AV2 challenge's points (not ground, |x|, |y| <= 50 m)" if r["format"] == "av2" else
             ": ground removed (y > -1.4 m, camera axes), the mean over scans"))
    av2 = r["format"] == "av2"
    head = "| flow | EPE3D (m) | Acc3DS % | Acc3DR % | Outliers3D % |" + (" EPE FD (m) | EPE FS (m) | EPE BS (m) | three-way EPE (m) |"
                                                                        if av2 else "")
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for name, m in r["rows"].items():
        acc_s, acc_r = (m["acc_strict"], m["acc_relax"]) if av2 else (m["acc3d_strict"], m["acc3d_relax"])
        line = f"| {name} | {m['epe3d']:.4f} | {100 * acc_s:.1f} | {100 * acc_r:.1f} | {100 * m['outliers']:.1f} |"
        if av2:
            line += (f" {m['epe_foreground_dynamic']:.4f} | {m['epe_foreground_static']:.4f} | "
                     f"{m['epe_background_static']:.4f} | {m['epe_three_way']:.4f} |")
        print(line)
    if args.output:
        atomic_write_text(Path(args.output), json.dumps({"checkpoint": str(args.checkpoint), "labelled": str(args.labelled),
                                                         "format": r["format"], "scans": scans, "rows": r["rows"],
                                                         "per_scan": r["per_scan"]}, indent=2))
    return 0


def _segmentation(args: argparse.Namespace, r: dict) -> int:
    from ..utils.atomic import atomic_write_text

    for note in r["notes"]:
        print(f"meteornet eval: note: {note}", file=sys.stderr)
    print(f"{args.checkpoint} on SemanticKITTI {', '.join(r['scans'])}: {r['windows']} window(s), {r['points']:,} "
          "scored points of their newest frames; SemanticKITTI ids -> the network's classes:")
    print("| class | SemanticKITTI ids | IoU % |")
    print("|---|---|---|")
    for name, iou in r["iou"].items():
        shown = "-" if iou != iou else f"{100 * iou:.1f}"  # NaN: in neither the labels nor the predictions
        print(f"| {name} | {', '.join(map(str, r['mapping'][name]))} | {shown} |")
    print(f"mIoU over the shared classes present: {100 * r['miou']:.1f} %"
          + (f" (not in SemanticKITTI: {', '.join(r['unmapped_classes'])})" if r["unmapped_classes"] else ""))
    if args.output:
        atomic_write_text(Path(args.output), json.dumps({"checkpoint": str(args.checkpoint), "labelled": str(args.labelled),
                                                         **{k: v for k, v in r.items() if k != "notes"}}, indent=2))
    return 0
