"""The verbs that run a trained network or train one: train, eval, predict, show, export."""

from __future__ import annotations

import argparse
import json
import os
import sys


def train(args: argparse.Namespace) -> int:
    from ..config import resolve_config, run_dir, to_yaml
    from ..engine.trainer import fit, plain

    if args.config is None and args.preset is None:
        print("meteornet train: give --config FILE or --preset NAME (see `meteornet presets`)", file=sys.stderr)
        return 2
    overrides = list(args.overrides)
    if args.out:
        overrides.append(f"out_dir={args.out}")
    if args.device:
        overrides.append(f"train.device={args.device}")
    cfg = resolve_config(args.config, preset=args.preset, overrides=overrides)
    if int(os.environ.get("RANK", "0")) == 0:
        shown = {**plain(cfg), "out_dir": str(run_dir(cfg))}  # the folder actually used, not its pattern
        print("# resolved configuration\n" + to_yaml(shown), flush=True)
    if args.dry_run:
        from ..config import as_run_config
        from ..engine.build import build_model, check_eval_split, resolve_device
        from ..models import count_parameters

        rc = as_run_config(cfg)
        resolve_device(rc.train.device, "--device" if args.device else "train.device")
        check_eval_split(rc)
        model = build_model(rc)
        print(f"# model: {cfg['model']['name']}, {count_parameters(model):,} parameters")
        for name, child in model.named_children():
            print(f"  {name}: {type(child).__name__}, {count_parameters(child):,} parameters")
        print(f"# dry run: nothing written (a real run writes {run_dir(cfg)})")
        return 0
    fit(cfg, resume=args.resume)
    return 0


def evaluate(args: argparse.Namespace) -> int:
    import torch

    from ..engine.run import load_run
    from ..engine.build import check_flow_reference, make_loader
    from ..engine.evaluate import evaluate as run_evaluation, format_metric, scalar_metrics
    from ..engine.trainer import plain
    from ..utils.atomic import atomic_write_text
    from ..utils.paths import output_file

    if args.output:
        output_file(args.output, "--output", (".json",))  # refused before the evaluation, not after it
    if args.batch_size is not None and args.batch_size < 1:
        raise ValueError(f"--batch-size must be >= 1, got {args.batch_size}")
    from pathlib import Path

    from ..engine.run_lock import RunFolderBusy, holder

    who = holder(Path(args.checkpoint).parent)
    if who is not None:
        raise RunFolderBusy(f"{Path(args.checkpoint).parent} is being written by {who}: its checkpoints change while it "
                            "trains; evaluate it when that run has ended")
    run = load_run(args.checkpoint, args.device, data_root=args.data_root or None, data_root_name="--data-root")
    cfg, model, task, dev = run.rc, run.model, run.task, run.device
    split = args.split or cfg.eval.split
    if args.backward_flow != "given":
        if cfg.task != "flow" or getattr(model, "grouping", None) != "chained":
            raise ValueError(f"--backward-flow {args.backward_flow} applies to scene-flow networks with chained-flow "
                             f"grouping; {args.checkpoint} is a {cfg.task} {cfg.model['name']} network with "
                             f"{getattr(model, 'grouping', 'no')} grouping")
        task.backward_flow = args.backward_flow
    ds = run.dataset(split)
    check_flow_reference(model, ds)
    if args.bf16 and dev.type == "cpu":
        from ..nn.mlp import fused_linear_available

        if not fused_linear_available(torch.bfloat16):
            print("meteornet eval: note: this CPU has no native bfloat16 kernels in oneDNN (they need AVX-512 or AMX): "
                  "bfloat16 runs emulated, 7-9x slower than float32 (MeteorNet-seg-m, measured on an AVX2 CPU)", file=sys.stderr)
    metrics = run_evaluation(model, task, make_loader(ds, args.batch_size or cfg.eval.batch_size or cfg.train.batch_size), dev,
                       bf16=args.bf16)
    protocol = getattr(ds, "protocol", None)
    print(f"{args.checkpoint} on {cfg.data.name} {split} ({len(ds)} samples)" + (f", protocol: {protocol}" if protocol else "")
          + (", bfloat16 autocast" if args.bf16 else "")
          + (f", backward flows by {args.backward_flow}" if args.backward_flow != "given" else "") + ":")
    for k, v in scalar_metrics(metrics).items():
        print(f"  {k:>14}: {format_metric(k, v)}")
    if args.output:
        atomic_write_text(Path(args.output), json.dumps(plain({"checkpoint": str(args.checkpoint), "split": split, "protocol": protocol,
                                                               "bf16": args.bf16, "backward_flow": args.backward_flow,
                                                               "metrics": metrics}), indent=2))
    return 0


def show(args: argparse.Namespace) -> int:
    from .. import show as pictures
    from ..utils.paths import need_file, output_file

    if args.checkpoint is None:
        return _show_recordings(args)
    if args.input and len(args.input) > 1:
        raise ValueError(f"--checkpoint draws one --input, got {len(args.input)}")
    if args.extent is not None:
        raise ValueError("--extent applies without --checkpoint (recordings side by side)")
    need_file(args.checkpoint, "--checkpoint")
    out = output_file(args.output, "--output", (".rrd", ".png", ".gif"))
    png = out.suffix.lower() == ".png"
    count = args.count if args.count is not None else (1 if png else 4)
    if count < 1:
        raise ValueError(f"--count must be >= 1, got {count}")
    if png and count > 1:
        raise ValueError(f"--output {out}: a .png holds one sample; write a .gif or .rrd for --count {count}")
    if args.input:
        frames, classes = _recording_frames(args, count)
    else:
        frames, classes = pictures.sequence_from_run(args.checkpoint, split=args.split, index=args.index, count=count,
                                                     device=args.device)
    if out.suffix.lower() == ".rrd":
        pictures.write_rerun(frames, out, classes=classes)
    else:
        pictures.write_picture(frames, out, view=args.view, classes=classes)
    if args.input:
        which = f"window {args.index}" if count == 1 else f"windows {args.index} to {args.index + count - 1}"
        print(f"wrote {out} ({args.input[0]}: {which}, the network's output at every point of the frame)")
        return 0
    which = f"sample {args.index}" if count == 1 else f"samples {args.index} to {args.index + count - 1}, one frame each"
    print(f"wrote {out} ({args.split} {which})")
    return 0


def _show_recordings(args: argparse.Namespace) -> int:
    """``show`` without a checkpoint: frame ``--index`` of every ``--input``, side by side from
    above, coloured by height."""
    import itertools

    from ..show import write_clouds
    from ..sources import open_source
    from ..utils.paths import output_file

    if not args.input:
        raise ValueError("show needs --checkpoint (a run's predictions) or --input (recordings to draw)")
    out = output_file(args.output, "--output", (".png",))
    if args.count not in (None, 1):
        raise ValueError("--count applies with --checkpoint; without one show draws one frame of each --input")
    if args.extent is not None and not args.extent > 0:
        raise ValueError(f"--extent must be > 0 metres, got {args.extent}")
    if args.index < 0:
        raise ValueError(f"--index must be >= 0, got {args.index}")
    clouds = []
    for path in args.input:
        src = open_source(path)
        frame = next(itertools.islice(src, args.index, None), None)
        if frame is None:
            raise ValueError(f"--index {args.index}: {path} has fewer frames")
        clouds.append((str(path), frame.points))
    write_clouds(clouds, out, extent=args.extent)
    print(f"wrote {out} (frame {args.index} of {', '.join(args.input)}, from above, coloured by height)")
    return 0


def _recording_frames(args: argparse.Namespace, count: int) -> tuple[list[dict], list[str] | None]:
    """``show --input``: the windows ``--index`` .. ``--index + count - 1`` of a recording
    streamed through the checkpoint's network (as ``predict --stream``), drawn at every point."""
    from ..engine.extent import CLI_NAMES
    from ..stream.predict import predict_stream

    r = predict_stream(args.checkpoint, args.input[0], None, device=args.device, names=CLI_NAMES)
    for note in r["notes"]:  # as predict --stream says them (frames in tiles, invalid points, timestamps)
        print(f"meteornet show: note: {note}", file=sys.stderr)
    res = r["result"]
    windows = [int(i) for i in res["frames"]]
    if not 0 <= args.index < len(windows) or args.index + count > len(windows):
        raise ValueError(f"--index {args.index} --count {count}: {args.input[0]} gives {len(windows)} windows")
    frames = []
    for k in range(args.index, args.index + count):
        i = windows[k]
        key = "labels" if f"labels_{i}" in res else "flow"
        if f"{key}_{i}" not in res:
            raise ValueError(f"{args.checkpoint}: show draws segmentation and scene-flow networks")
        frames.append({"points": res[f"points_{i}"], key: res[f"{key}_{i}"], "timestamp": float(res["timestamps"][k])})
    classes = [str(c) for c in res["class_names"]] if "class_names" in res else None
    return frames, classes


def export(args: argparse.Namespace) -> int:
    from ..deploy import export_checkpoint
    from ..utils.paths import need_file, output_file

    need_file(args.checkpoint, "checkpoint")
    output_file(args.output, "output", (".pt2",) if args.format == "torch-export" else (".onnx",))
    if args.num_points is not None and args.num_points < 1:
        raise ValueError(f"--num-points must be >= 1, got {args.num_points}")
    info = export_checkpoint(args.checkpoint, args.format, args.output, num_points=args.num_points,
                             dynamic=not args.static, check=not args.no_check)
    rng = info["accepts"]

    def span(lo, hi):
        return f"{lo}" if lo == hi else f"{lo} to {hi if hi is not None else 'any'}"

    print(f"wrote {info['output']} ({info['bytes'] / 1e6:.1f} MB): {info['model']}, inputs {', '.join(info['inputs'])}; "
          f"batch {span(*rng['batch'])}, points per frame {span(*rng['points'])}"
          + (" (and at least what its sampling needs: the ops say so)" if rng["points"][1] is None else ""))
    check = info.get("check")
    if isinstance(check, dict):
        print(f"check: {check['points']} points per frame, max |exported - PyTorch| = {check['max_abs_diff']:.2e}")
    elif check:
        print(f"check {check}")
    return 0


def predict(args: argparse.Namespace) -> int:
    from ..engine.extent import CLI_NAMES
    from ..engine.predict import predict as predict_files
    from ..utils.paths import need_file, output_file

    if args.stream:
        from ..stream.predict import predict_stream

        output_file(args.output, "--output", (".npz",))
        if len(args.input) != 1:
            raise ValueError("--stream reads one recording: --input FOLDER | FILE.bag | FILE.mcap | ROS2_BAG_FOLDER | "
                             "FILE.osf | FILE.pcap | ARGOVERSE2_LOG")
        if args.backward_flow or args.flow_checkpoint:
            raise ValueError("--stream takes no backward flow files or flow checkpoint (--backward-flow / "
                             "--flow-checkpoint): a chained network's are estimated by ICP (--icp-backward-flow)")
        if args.num_points is not None and args.num_points < 1:
            raise ValueError(f"--num-points must be >= 1, got {args.num_points}")
        r = predict_stream(args.checkpoint, args.input[0], args.output, topic=args.topic, num_points=args.num_points,
                           device=args.device, layout=args.bin_fields, metadata=args.metadata,
                           keep_invalid=args.keep_invalid, normalize_intensity=args.normalize_intensity,
                           icp_backward_flow=args.icp_backward_flow, tiling=args.tiling,
                           ignore_extent=args.ignore_extent, names=CLI_NAMES)
        for note in r.get("notes") or []:
            print(f"meteornet predict: note: {note}", file=sys.stderr)
        w = r["windows"]
        print(f"{w} window{'s' if w != 1 else ''} -> {r['output']} (reused per frame: {r['rule']})")
        return 0
    for opt in ("metadata", "keep_invalid", "normalize_intensity"):
        if getattr(args, opt):
            raise ValueError(f"--{opt.replace('_', '-')} applies with --stream")
    if args.topic:
        raise ValueError("--topic applies with --stream")
    output_file(args.output, "--output", (".npz", ".ply"))
    if args.num_points is not None and args.num_points < 1:
        raise ValueError(f"--num-points must be >= 1, got {args.num_points}")
    for f in [*args.input, *(args.backward_flow or [])]:
        need_file(f, "--input" if f in args.input else "--backward-flow")

    out = predict_files(args.checkpoint, args.input, args.output, num_points=args.num_points, device=args.device,
                        backward_flow=args.backward_flow, flow_checkpoint=args.flow_checkpoint, layout=args.bin_fields,
                        icp_backward_flow=args.icp_backward_flow, tiling=args.tiling,
                        ignore_extent=args.ignore_extent, names=CLI_NAMES)
    if "extent_note" in out:
        print(f"meteornet predict: note: {out['extent_note']}", file=sys.stderr)
    if int(out.get("invalid_points", 0)):
        print(f"meteornet predict: note: {int(out['invalid_points']):,} invalid points (NaN, inf or at the origin, a "
              "sensor's 'no return') left out of the network's input; their labels are -1 (flow NaN)", file=sys.stderr)
    if str(args.output).lower().endswith(".ply"):
        flow = "flow" in out
        n = len(out["points"] if flow else out["labels"])
        print(f"wrote {args.output}: the {'reference' if flow else 'newest'} frame's {n} points, each with "
              + ("its flow (flow_x, flow_y, flow_z)" if flow else "its predicted class (label; class names in the header)"))
    else:
        print(f"wrote {args.output}: " + ", ".join(f"{k} {tuple(v.shape)}" for k, v in out.items()))
    return 0
