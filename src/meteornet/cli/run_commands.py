"""The verbs that run a trained network or train one: train, eval, predict, show, export."""

from __future__ import annotations

import argparse
import contextlib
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

    if args.labelled:
        from .labelled import evaluate_labelled

        return evaluate_labelled(args)
    _only_with(args, ("refine", "ignore_extent"), "--labelled")
    if args.tiling != "auto":
        raise ValueError("--tiling applies with --labelled")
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

    if args.extent is not None and not args.extent > 0:
        raise ValueError(f"--extent must be > 0 metres, got {args.extent}")
    if not args.input:
        _only_with(args, ("topic", "bin_fields", "metadata", "keep_invalid", "normalize_intensity", "glob", "refine"),
                   "--input (a recording)")
    if args.checkpoint is None:
        return _show_recordings(args)
    if args.input and len(args.input) > 1:
        raise ValueError(f"--checkpoint draws one --input, got {len(args.input)}")
    need_file(args.checkpoint, "--checkpoint")
    out = output_file(args.output, "--output", (".rrd", ".png", ".gif"))
    if args.extent is not None and out.suffix.lower() == ".rrd":
        raise ValueError("--extent applies to pictures (.png / .gif); a Rerun recording is drawn whole")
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
        pictures.write_picture(frames, out, view=args.view, classes=classes, extent=args.extent)
    if args.input:
        which = f"window {args.index}" if count == 1 else f"windows {args.index} to {args.index + count - 1}"
        how = "the network's flow refined by rigid motions" if args.refine else "the network's output"
        print(f"wrote {out} ({args.input[0]}: {which}, {how} at every point of the frame)")
        return 0
    which = f"sample {args.index}" if count == 1 else f"samples {args.index} to {args.index + count - 1}, one frame each"
    print(f"wrote {out} ({args.split} {which})")
    return 0


def _show_recordings(args: argparse.Namespace) -> int:
    """``show`` without a checkpoint: frame ``--index`` of every ``--input``, side by side from
    above, coloured by height."""
    import itertools

    from ..show import write_clouds
    from ..sources import CLI_NAMES, open_source
    from ..utils.paths import output_file

    if not args.input:
        raise ValueError("show needs --checkpoint (a run's predictions) or --input (recordings to draw)")
    out = output_file(args.output, "--output", (".png",))
    if args.count not in (None, 1):
        raise ValueError("--count applies with --checkpoint; without one show draws one frame of each --input")
    if args.index < 0:
        raise ValueError(f"--index must be >= 0, got {args.index}")
    clouds = []
    for path in args.input:
        src = open_source(path, args.topic, layout=args.bin_fields, metadata=args.metadata, keep_invalid=args.keep_invalid,
                          normalize_intensity=args.normalize_intensity, names=CLI_NAMES, pattern=args.glob)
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

    r = predict_stream(args.checkpoint, args.input[0], None, device=args.device, names=CLI_NAMES, topic=args.topic,
                       layout=args.bin_fields, metadata=args.metadata, keep_invalid=args.keep_invalid,
                       normalize_intensity=args.normalize_intensity, pattern=args.glob, refine=args.refine)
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
        truth = _true_flow(args.input[0], res, i) if key == "flow" else None
        if truth is not None:  # an Argoverse 2 log's labelled sweep: truth | prediction | error
            frames[-1]["true_flow"] = truth
    classes = [str(c) for c in res["class_names"]] if "class_names" in res else None
    return frames, classes


def _only_with(args: argparse.Namespace, options: tuple[str, ...], when: str) -> None:
    """Refuse, by its name, the first of ``options`` given though it applies only ``when``."""
    for opt in options:
        if getattr(args, opt):
            raise ValueError(f"--{opt.replace('_', '-')} applies with {when}")


@contextlib.contextmanager
def _too_few_points(args: argparse.Namespace):
    """``--num-points`` below what the network's sampling layers take: the op's message (which
    names a Python argument) becomes the smallest number that works."""
    try:
        yield
    except ValueError as err:
        if args.num_points is None or "allow_repeat" not in str(err):
            raise
        from ..deploy.onnx_model import min_points_per_frame
        from ..engine.predict import _points_per_frame
        from ..engine.run import load_run

        run = load_run(args.checkpoint)
        need = min_points_per_frame(run.model, max(args.num_points, _points_per_frame(run.rc)))
        raise ValueError(f"--num-points {args.num_points}: the network samples more points per frame than that; give "
                         f"--num-points {need} or more (default: as in training)") from None


def _true_flow(source: str, res: dict, i: int):
    """The labelled flow of window ``i``'s reference frame where the recording has one: an
    Argoverse 2 log with ``flow_labels.feather`` (its first sweep, row for row); else None."""
    from pathlib import Path

    if not (Path(source) / "flow_labels.feather").is_file() or int(res.get(f"reference_{i}", -1)) != 0:
        return None
    from ..data.real.argoverse2_flow import read_av2_flow_pair

    pair = read_av2_flow_pair(source)
    return pair.flow if len(pair.flow) == len(res[f"points_{i}"]) else None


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
    from pathlib import Path

    from ..engine.extent import CLI_NAMES
    from ..engine.predict import predict as predict_files
    from ..utils.paths import check_writable, need_file, output_file

    if args.stream:
        from ..stream.predict import predict_stream

        if str(args.output).lower().endswith(".npz"):
            output_file(args.output, "--output", (".npz",))
        else:  # a folder: one file per window as each is done
            check_writable(Path(args.output).parent, f"--output {args.output}")
        if args.frame_format != "npz" and str(args.output).lower().endswith(".npz"):
            raise ValueError(f"--frame-format {args.frame_format}: per-window files go into a folder; give --output DIR")
        if len(args.input) != 1:
            raise ValueError("--stream reads one recording: --input FOLDER | FILE.bag | FILE.mcap | ROS2_BAG_FOLDER | "
                             "FILE.osf | FILE.pcap | ARGOVERSE2_LOG")
        if args.sequence:
            raise ValueError("--sequence applies to point files (predict without --stream)")
        if args.backward_flow or args.flow_checkpoint:
            raise ValueError("--stream takes no backward flow files or flow checkpoint (--backward-flow / "
                             "--flow-checkpoint): a chained network's are estimated by ICP (--icp-backward-flow)")
        if args.num_points is not None and args.num_points < 1:
            raise ValueError(f"--num-points must be >= 1, got {args.num_points}")
        with _too_few_points(args):
            r = predict_stream(args.checkpoint, args.input[0], args.output, topic=args.topic, num_points=args.num_points,
                               device=args.device, layout=args.bin_fields, metadata=args.metadata,
                               keep_invalid=args.keep_invalid, normalize_intensity=args.normalize_intensity,
                               icp_backward_flow=args.icp_backward_flow, tiling=args.tiling,
                               ignore_extent=args.ignore_extent, names=CLI_NAMES, pattern=args.glob, strict=args.strict,
                               frame_format=args.frame_format, refine=args.refine,
                               on_note=lambda n: print(f"meteornet predict: warning: {n}", file=sys.stderr, flush=True))
        for note in r.get("notes") or []:
            print(f"meteornet predict: note: {note}", file=sys.stderr)
        w = r["windows"]
        print(f"{w} window{'s' if w != 1 else ''} -> {r['output']} (reused per frame: {r['rule']})")
        return 0
    _only_with(args, ("metadata", "keep_invalid", "normalize_intensity", "glob", "strict", "topic"), "--stream")
    if args.frame_format != "npz":
        raise ValueError("--frame-format applies with --stream (per-window files); predict writes one --output")
    output_file(args.output, "--output", (".npz", ".ply"))
    if args.num_points is not None and args.num_points < 1:
        raise ValueError(f"--num-points must be >= 1, got {args.num_points}")
    for f in args.input:
        if os.path.isdir(f):
            raise ValueError(f"--input {f} is a folder: predict reads one point file per frame (oldest first); to run a "
                             "recording (a folder of frames, a bag, ...) window by window, add --stream")
    for f in [*args.input, *(args.backward_flow or [])]:
        need_file(f, "--input" if f in args.input else "--backward-flow")

    with _too_few_points(args):
        out = predict_files(args.checkpoint, args.input, args.output, num_points=args.num_points, device=args.device,
                            backward_flow=args.backward_flow, flow_checkpoint=args.flow_checkpoint, layout=args.bin_fields,
                            icp_backward_flow=args.icp_backward_flow, tiling=args.tiling,
                            ignore_extent=args.ignore_extent, names=CLI_NAMES, sequence=args.sequence,
                            refine=args.refine)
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
