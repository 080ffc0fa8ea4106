"""Command-line interface: ``meteornet <verb> ...``.

``train`` / ``eval`` / ``predict`` / ``presets`` run the engine; ``reproduce`` the paper's
tables; ``bench`` the side-by-side benchmarks; ``info`` versions and backends. Under
``torchrun --nproc_per_node=N -m meteornet train ...`` training uses DDP.
"""

from __future__ import annotations

import argparse
import os
import json
import sys


def _info(_: argparse.Namespace) -> int:
    import platform

    import numba
    import numpy
    import torch

    from . import __version__

    print(f"meteornet {__version__}")
    print(f"python {platform.python_version()}, torch {torch.__version__}, numpy {numpy.__version__}, numba {numba.__version__}")
    print(f"torch threads {torch.get_num_threads()}, numba threads {numba.config.NUMBA_NUM_THREADS}")
    print(f"CUDA available: {torch.cuda.is_available()}")
    from .ops import _backend

    cuda = "triton" if _backend.triton_available() else "torch (pip install 'meteornet[gpu]' for the Triton kernels)"
    print(f"ops backends: numba on CPU tensors, {cuda} on CUDA tensors")
    try:
        layer, why = _backend.threading_report()
        print(f"numba threading layer: {layer} ({why})")
    except ValueError as err:
        print(f"numba threading layer: refused: {err}")
    if os.environ.get("METEORNET_OPS_BACKEND"):
        print(f"METEORNET_OPS_BACKEND={os.environ['METEORNET_OPS_BACKEND']} replaces 'auto'")
    from importlib import metadata

    extras = {"deploy": ("onnx", "onnxscript", "onnxruntime"), "sensors": ("rosbags", "mcap"),
              "show": ("rerun-sdk", "matplotlib", "pillow")}
    for extra, pkgs in extras.items():
        have = []
        for pkg in pkgs:
            try:
                have.append(f"{pkg} {metadata.version(pkg)}")
            except metadata.PackageNotFoundError:
                have.append(f"{pkg} missing")
        print(f"[{extra}]: " + ", ".join(have))
    return 0


def _train(args: argparse.Namespace) -> int:
    from .config import resolve_config, to_yaml
    from .engine.trainer import fit, plain

    if args.config is None and args.preset is None:
        print("meteornet train: give --config FILE or --preset NAME (see `meteornet presets`)", file=sys.stderr)
        return 2
    overrides = list(args.overrides)
    if args.out:
        overrides.append(f"out_dir={args.out}")
    if args.device:
        overrides.append(f"train.device={args.device}")
    cfg = resolve_config(args.config, preset=args.preset, overrides=overrides)
    from .config import run_dir

    if int(os.environ.get("RANK", "0")) == 0:
        shown = {**plain(cfg), "out_dir": str(run_dir(cfg))}  # the folder actually used, not its pattern
        print("# resolved configuration\n" + to_yaml(shown), flush=True)
    if args.dry_run:
        from .engine.build import build_model, resolve_device
        from .models import count_parameters

        resolve_device(cfg["train"]["device"], "--device" if args.device else "train.device")
        model = build_model(cfg)
        print(f"# model: {cfg['model']['name']}, {count_parameters(model):,} parameters")
        for name, child in model.named_children():
            print(f"  {name}: {type(child).__name__}, {count_parameters(child):,} parameters")
        print(f"# dry run: nothing written (a real run writes {run_dir(cfg)})")
        return 0
    fit(cfg, resume=args.resume)
    return 0


def _eval(args: argparse.Namespace) -> int:
    import torch

    from .engine.run import load_run
    from .engine.build import check_flow_reference, make_loader
    from .engine.trainer import evaluate, format_metric, plain, scalar_metrics
    from .utils.atomic import atomic_write_text
    from .utils.paths import output_file

    if args.output:
        output_file(args.output, "--output", (".json",))  # refused before the evaluation, not after it
    if args.batch_size is not None and args.batch_size < 1:
        raise ValueError(f"--batch-size must be >= 1, got {args.batch_size}")
    from pathlib import Path

    from .engine.run_folder import RunFolderBusy, holder

    who = holder(Path(args.checkpoint).parent)
    if who is not None:
        raise RunFolderBusy(f"{Path(args.checkpoint).parent} is being written by {who}: its checkpoints change while it "
                            "trains; evaluate it when that run has ended")
    run = load_run(args.checkpoint, args.device, data_root=args.data_root or None, data_root_name="--data-root")
    cfg, model, task, dev = run.rc, run.model, run.task, run.device
    split = args.split or cfg.eval.split
    ds = run.dataset(split)
    check_flow_reference(model, ds)
    if args.bf16 and dev.type == "cpu":
        from .nn.mlp import fused_linear_available

        if not fused_linear_available(torch.bfloat16):
            print("meteornet eval: note: this CPU has no native bfloat16 kernels in oneDNN (they need AVX-512 or AMX): "
                  "bfloat16 runs emulated, slower than float32 (measured 4-7x on AVX2)", file=sys.stderr)
    metrics = evaluate(model, task, make_loader(ds, args.batch_size or cfg.eval.batch_size or cfg.train.batch_size), dev,
                       bf16=args.bf16)
    protocol = getattr(ds, "protocol", None)
    print(f"{args.checkpoint} on {cfg.data.name} {split} ({len(ds)} samples)" + (f", protocol: {protocol}" if protocol else "")
          + (", bfloat16 autocast" if args.bf16 else "") + ":")
    for k, v in scalar_metrics(metrics).items():
        print(f"  {k:>14}: {format_metric(k, v)}")
    if args.output:
        atomic_write_text(Path(args.output), json.dumps(plain({"checkpoint": str(args.checkpoint), "split": split, "protocol": protocol,
                                                               "bf16": args.bf16, "metrics": metrics}), indent=2))
    return 0


def _show(args: argparse.Namespace) -> int:
    from . import show
    from .utils.paths import need_file, output_file

    need_file(args.checkpoint, "--checkpoint")
    out = output_file(args.output, "--output", (".rrd", ".png", ".gif"))
    png = out.suffix.lower() == ".png"
    count = args.count if args.count is not None else (1 if png else 4)
    if count < 1:
        raise ValueError(f"--count must be >= 1, got {count}")
    if png and count > 1:
        raise ValueError(f"--output {out}: a .png holds one sample; write a .gif or .rrd for --count {count}")
    frames, classes = show.sequence_from_run(args.checkpoint, split=args.split, index=args.index, count=count,
                                             device=args.device)
    if out.suffix.lower() == ".rrd":
        show.write_rerun(frames, out, classes=classes)
    else:
        show.write_picture(frames, out, view=args.view, classes=classes)
    which = f"sample {args.index}" if count == 1 else f"samples {args.index} to {args.index + count - 1}, one frame each"
    print(f"wrote {out} ({args.split} {which})")
    return 0


def _export(args: argparse.Namespace) -> int:
    from .deploy import export_checkpoint
    from .utils.paths import need_file, output_file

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


def _predict(args: argparse.Namespace) -> int:
    from .engine.predict import predict
    from .utils.paths import need_file, output_file

    if args.stream:
        from .engine.predict import predict_stream

        output_file(args.output, "--output", (".npz",))
        if len(args.input) != 1:
            raise ValueError("--stream reads one recording: --input FOLDER | FILE.bag | FILE.mcap | ROS2_BAG_FOLDER")
        if args.backward_flow or args.flow_checkpoint:
            raise ValueError("--stream takes no backward flow (direct-grouping models only)")
        if args.num_points is not None and args.num_points < 1:
            raise ValueError(f"--num-points must be >= 1, got {args.num_points}")
        r = predict_stream(args.checkpoint, args.input[0], args.output, topic=args.topic, num_points=args.num_points,
                           device=args.device)
        print(f"{r['windows']} windows -> {r['output']} (reused per frame: {r['rule']})")
        return 0
    if args.topic:
        raise ValueError("--topic applies with --stream")
    output_file(args.output, "--output", (".npz", ".ply"))
    if args.num_points is not None and args.num_points < 1:
        raise ValueError(f"--num-points must be >= 1, got {args.num_points}")
    for f in [*args.input, *(args.backward_flow or [])]:
        need_file(f, "--input" if f in args.input else "--backward-flow")

    out = predict(args.checkpoint, args.input, args.output, num_points=args.num_points, device=args.device,
                  backward_flow=args.backward_flow, flow_checkpoint=args.flow_checkpoint)
    if str(args.output).lower().endswith(".ply"):
        flow = "flow" in out
        n = len(out["points"] if flow else out["labels"])
        print(f"wrote {args.output}: the {'reference' if flow else 'newest'} frame's {n} points, each with "
              + ("its flow (flow_x, flow_y, flow_z)" if flow else "its predicted class (label; class names in the header)"))
    else:
        print(f"wrote {args.output}: " + ", ".join(f"{k} {tuple(v.shape)}" for k, v in out.items()))
    return 0


def _data(args: argparse.Namespace) -> int:
    from .data.prepare import CHECKERS, PREPARERS

    if args.action == "export":
        from .config import DataConfig
        from .data import export
        from .data.registry import build_dataset

        cfg = DataConfig(name=args.dataset, params={"num_points": args.points}, cache="none", data_seed=args.seed,
                         **{f"{args.split}_size": args.size})
        if args.dataset == "synthetic_action":
            from .data.synthetic_action import ActionConfig, SyntheticAction

            ds = SyntheticAction(args.split, args.size, args.seed, ActionConfig(num_frames=args.frames, num_points=args.points))
            files = export.export_action_to_msr(ds, args.out, args.split)
        else:
            files = export.export_flow(build_dataset(cfg, args.split, args.frames), args.out, args.split)
        print(f"wrote {len(files)} files to {args.out}")
        return 0
    if args.action == "flow":
        from .engine.predict import backward_flow_synthia

        c = backward_flow_synthia(args.checkpoint, args.root, args.out, num_points=args.points, device=args.device)
        print(f"{c['written']} written, {c['skipped']} kept (already there), {c['first_frames']} first frames (zero flow)")
        return 0
    if args.action == "prepare":
        extra = {}
        if args.dataset == "kitti_seg":
            extra = {"num_frames": args.frames, "fov": not args.all_points}
        elif args.dataset == "synthia":
            extra = {"num_points": args.points or 16384, "seed": args.seed, "file_list": args.file_list,
                     "downsample": args.downsample}
        elif args.dataset == "kitti_flow":
            extra = {"kitti_raw": args.kitti_raw, "nearest": args.nearest}
        elif args.dataset == "flyingthings3d":
            extra = {"train_samples": args.train_samples or None, "test_samples": args.test_samples or None,
                     "num_points": args.points or 8192, "seed": args.seed, "axes": args.axes, "mask_rule": args.mask_rule}
        s = PREPARERS[args.dataset](args.raw, args.out, workers=args.workers, **extra)
        print(s.report())
        return 1 if s.failed else 0
    if args.allow_pickle and args.dataset != "msr_action":
        print(f"--allow-pickle applies to msr_action only, not {args.dataset}", file=sys.stderr)
        return 2
    from .utils.paths import need_dir

    need_dir(args.folder, "folder")
    problems = CHECKERS[args.dataset](args.folder, **({"allow_pickle": True} if args.allow_pickle else {}))
    for p in problems:
        print(p)
    print(f"{args.folder}: {'OK' if not problems else f'{len(problems)} problem(s)'}")
    return 1 if problems else 0


def _presets(_: argparse.Namespace) -> int:
    from .config import list_presets, read_preset

    for name in list_presets():
        p = read_preset(name)
        print(f"{name:32s} task={p.get('task')}, model={p.get('model', {}).get('name')}, data={p.get('data', {}).get('name')}, "
              f"frames={p.get('num_frames')}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    from . import __version__

    ap = argparse.ArgumentParser(prog="meteornet", description="MeteorNet for dynamic 3D point cloud sequences.")
    ap.add_argument("--version", action="version", version=f"meteornet {__version__}")
    sub = ap.add_subparsers(dest="verb", required=True)
    t = sub.add_parser("train", help="train a model from a YAML config or a shipped preset")
    t.add_argument("--config", help="YAML file (sections: task, model, data, train, eval, log)")
    t.add_argument("--preset", help="a shipped preset (see `meteornet presets`)")
    t.add_argument("--out", help="the run folder (default: runs/<name>)")
    t.add_argument("--resume", action="store_true", help="continue the run in the folder from its last.pt "
                   "(only train.epochs, the device, workers, threads and logging may change)")
    t.add_argument("--device", help="auto (default: CUDA if available), cpu, cuda or cuda:N (same as train.device=)")
    t.add_argument("--dry-run", action="store_true", help="print the resolved configuration and the model, write nothing")
    t.add_argument("overrides", nargs="*", help="dotted overrides, e.g. train.epochs=20 model.npoints=[512,128,32,8]")
    e = sub.add_parser("eval", help="evaluate a checkpoint on a split of its dataset")
    e.add_argument("--checkpoint", required=True, help="a checkpoint of a run (e.g. runs/NAME/best.pt)")
    e.add_argument("--split", choices=["train", "val", "test"], help="the split to evaluate (default: the run's eval.split)")
    e.add_argument("--batch-size", type=int, help="samples per batch (default: the run's eval or training batch size)")
    e.add_argument("--data-root", help="a prepared real dataset folder, in place of the checkpoint's")
    e.add_argument("--device", default="auto", help="auto (default: CUDA if available), cpu, cuda or cuda:N")
    e.add_argument("--output", help="also write the metrics to this JSON file")
    e.add_argument("--bf16", action="store_true", help="run the forward under bfloat16 autocast (to measure its accuracy change)")
    p = sub.add_parser("predict", help="run a checkpoint on point files (one per frame, oldest first)")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--input", required=True, nargs="+", help=".npy/.npz/.bin/.txt files, one per frame (or one sequence file)")
    p.add_argument("--output", required=True, help="an .npz file for the predictions (with class names), or a .ply "
                   "(segmentation: the newest frame's points with a label property; scene flow: the reference frame's "
                   "points with flow_x/y/z) for any point-cloud viewer")
    p.add_argument("--num-points", type=int, help="points per frame fed to the model (default: as in training)")
    p.add_argument("--backward-flow", nargs="+", metavar="FILE",
                   help="chained-flow models: the backward scene flow (N, 3) of each frame after the oldest, oldest "
                        "first (.npy, or .npz with backward_flow); a scene-flow model needs none for its last frame")
    p.add_argument("--flow-checkpoint", help="chained-flow models: a two-frame scene-flow checkpoint that estimates "
                                             "the backward flow instead (saved in the output as backward_flow_<t>)")
    p.add_argument("--device", default="auto", help="auto (default: CUDA if available), cpu, cuda or cuda:N")
    p.add_argument("--stream", action="store_true", help="--input is one recording (a folder of frames, a ROS 1 / ROS 2 "
                   "bag, an MCAP file): push its frames one by one, an output per window (.npz)")
    p.add_argument("--topic", help="--stream from a bag / MCAP file: the sensor_msgs/PointCloud2 topic (default: the only one)")
    w = sub.add_parser("show", help="pictures of a run's predictions on its data: a Rerun recording (.rrd) or PNG / GIF")
    w.add_argument("--checkpoint", required=True)
    w.add_argument("--output", required=True, help=".rrd (open with `rerun FILE`), .png (one sample) or .gif (every sample)")
    w.add_argument("--split", default="test", choices=["train", "val", "test"], help="the split to draw (default: test)")
    w.add_argument("--index", type=int, default=0, help="the first sample of the split")
    w.add_argument("--count", type=int, help="consecutive samples, one frame each (seg: the newest frame; flow: the "
                                             "reference frame); default 4, and 1 for a .png, which holds one")
    w.add_argument("--view", choices=("bev", "perspective"), default="bev")
    w.add_argument("--device", default="cpu", help="cpu (default), cuda, cuda:N or auto")
    x = sub.add_parser("export", help="a checkpoint's network as a torch.export program (.pt2) or an ONNX file, "
                                      "sampling and grouping inside the graph")
    x.add_argument("checkpoint")
    x.add_argument("output", help="the file to write (.pt2 for torch-export, .onnx for onnx)")
    x.add_argument("--format", required=True, choices=("torch-export", "onnx"))
    x.add_argument("--num-points", type=int, help="points per frame of the example traced (default: as in training)")
    x.add_argument("--static", action="store_true", help="fixed batch size 2 and points per frame (default: both dynamic)")
    x.add_argument("--no-check", action="store_true", help="do not run the written file against PyTorch")
    sub.add_parser("presets", help="list the shipped training presets")
    d = sub.add_parser("data", help="prepare a real dataset from its raw files, or check a prepared folder")
    dsub = d.add_subparsers(dest="action", required=True)
    dp = dsub.add_parser("prepare", help="raw files -> prepared folder (parallel, resumable, atomic)")
    from .data.prepare import CHECKERS, PREPARERS

    dp.add_argument("dataset", choices=sorted(PREPARERS))
    dp.add_argument("--raw", required=True, help="the folder of the raw download")
    dp.add_argument("--out", required=True, help="the prepared folder (existing outputs are kept)")
    dp.add_argument("--workers", type=int, help="processes (default: one per CPU)")
    dp.add_argument("--frames", type=int, default=1, help="kitti_seg: frames per sample (past frames from the raw drives)")
    dp.add_argument("--all-points", action="store_true", help="kitti_seg: keep the points outside camera 2's view (they are unlabelled)")
    dp.add_argument("--train-samples", type=int, default=20000, help="flyingthings3d: 4-frame training samples (0: all)")
    dp.add_argument("--test-samples", type=int, default=2000, help="flyingthings3d: 4-frame test samples (0: all)")
    dp.add_argument("--points", type=int, help="points per frame (flyingthings3d: 8192, synthia: 16384)")
    dp.add_argument("--file-list", help="synthia: prepare only the frames of this list (SEQ/FFFFFF per line)")
    dp.add_argument("--downsample", type=float, default=16.0,
                    help="synthia: keep 1 point in this many (distance-weighted draw) before farthest point sampling "
                    "(default 16, the released command's downsample_rate; its script's own default is 4)")
    dp.add_argument("--seed", type=int, default=0, help="seed of the sample draw and the point subsets")
    dp.add_argument("--kitti-raw", help="kitti_flow: the KITTI raw drives (<date>/calib_*.txt, <date>/<drive>/velodyne_points); "
                    "--raw is then the scene flow 2015 release (devkit/, training/)")
    dp.add_argument("--nearest", action="store_true",
                    help="kitti_flow: each point takes the flow of the nearest valid pixel of its 4x4 window (the released "
                    "script ends on the farthest)")
    dp.add_argument("--axes", choices=["flownet3d", "image"], default="flownet3d",
                    help="flyingthings3d: FlowNet3D's frame (y up, as its released files; default) or the image's (y down)")
    dp.add_argument("--mask-rule", choices=["disparity", "flownet3d"], default="disparity",
                    help="flyingthings3d: visibility in the next frame by a two-sided disparity test (default) or "
                    "FlowNet3D's one-sided depth test")
    dx = dsub.add_parser("export", help="write a generated dataset in a real dataset's format (MSRAction3D / KITTI / FlyingThings3D)")
    dx.add_argument("dataset", choices=["synthetic_action", "synthetic_flow"])
    dx.add_argument("--out", required=True)
    dx.add_argument("--split", default="train", choices=["train", "val", "test"])
    dx.add_argument("--size", type=int, default=140, help="sequences (synthetic_action: a multiple of 14)")
    dx.add_argument("--frames", type=int, default=12, help="frames per sequence (synthetic_flow: 2 -> FlyingThings3D, 4 -> KITTI)")
    dx.add_argument("--points", type=int, default=512)
    dx.add_argument("--seed", type=int, default=0)
    df = dsub.add_parser("flow", help="estimate the backward flow chained-flow grouping needs (the paper's off-line step)")
    df.add_argument("dataset", choices=["synthia"])
    df.add_argument("--checkpoint", required=True, help="a two-frame scene-flow checkpoint (e.g. flownet3d)")
    df.add_argument("--root", required=True, help="the prepared folder")
    df.add_argument("--out", required=True, help="the flow folder (data.params.flow_root); existing files are kept")
    df.add_argument("--points", type=int, help="points per frame fed to the model (default: as in training)")
    df.add_argument("--device", default="auto")
    dc = dsub.add_parser("check", help="report every problem of a prepared folder, with its file")
    dc.add_argument("dataset", choices=sorted(CHECKERS))
    dc.add_argument("folder")
    dc.add_argument("--allow-pickle", action="store_true",
                    help="msr_action: read the original code's pickled point_clouds files (only for files you trust)")
    b = sub.add_parser("bench", help="side-by-side benchmarks (ops: geometric ops vs peer libraries)")
    b.add_argument("target", choices=["ops"])
    b.add_argument("rest", nargs=argparse.REMAINDER, help="options of the benchmark (see `meteornet bench ops --help`)")
    r = sub.add_parser("reproduce", help="reproduce a table (toy: grids versus point clouds; synthetic: the three tasks; "
                       "flow-ladder: does a scene-flow network learn)")
    r.add_argument("target", choices=["toy", "synthetic", "flow-ladder"])
    r.add_argument("rest", nargs=argparse.REMAINDER, help="options (see `meteornet reproduce toy --help`)")
    sub.add_parser("info", help="versions, threads and backends")
    rn = sub.add_parser("runs", help="list the run folders below a folder: preset, model, epochs, best metric, status")
    rn.add_argument("folder", nargs="?", default="runs", help="where to look (default: runs)")
    # dotted overrides may stand anywhere on the line, also after an option (argparse's
    # intermixed parsing does not support subcommands, so leftovers that are overrides join them)
    args, extra = ap.parse_known_args(argv)
    if extra:
        if hasattr(args, "overrides") and all("=" in x and not x.startswith("-") for x in extra):
            args.overrides = [*args.overrides, *extra]
        else:
            ap.error("unrecognized arguments: " + " ".join(extra))
    if args.verb in ("bench", "reproduce", "train", "eval", "predict"):
        from .utils import tune_malloc

        tune_malloc()
    try:
        return _dispatch(args)
    except KeyboardInterrupt as stop:
        from .engine.trainer import TrainingInterrupted

        if isinstance(stop, TrainingInterrupted):  # last.pt saved
            msg = str(stop)
        elif args.verb == "train":  # a second Ctrl-C: stopped at once
            msg = "stopped at once; the last checkpoint written before is kept (resume with --resume)"
        else:
            msg = INTERRUPTED.get(args.verb, "interrupted; nothing is half-written")
        print(f"meteornet {args.verb}: {msg}", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, FileExistsError, RuntimeError, OSError) as err:
        from .config import ConfigError
        from .engine.run_folder import RunFolderBusy
        from .engine.trainer import NonFiniteLossError

        if isinstance(err, OSError) and not isinstance(err, (FileNotFoundError, FileExistsError)):
            # a path that cannot be written or read (permissions, a read-only or full disk)
            where = f" {err.filename}" if getattr(err, "filename", None) else ""
            print(f"meteornet {args.verb}: error: cannot use{where}: {err.strerror or err}", file=sys.stderr)
            return 1
        if isinstance(err, (ConfigError, NonFiniteLossError, RunFolderBusy, FileNotFoundError, FileExistsError)) or type(err) is ValueError:
            print(f"meteornet {args.verb}: error: {err}", file=sys.stderr)
            return 1
        raise


#: what Ctrl-C leaves behind, per verb (every output is written atomically at its end)
INTERRUPTED = {
    "eval": "interrupted; nothing written",
    "predict": "interrupted; no output written (outputs are written whole at the end)",
    "export": "interrupted; nothing written (the file is written whole at the end)",
    "show": "interrupted; nothing written",
    "data": "interrupted; every file written so far is complete, none half-written: run the same command again "
            "to go on (existing outputs are kept)",
    "reproduce": "interrupted; every run and table written so far is complete, none half-written",
    "bench": "interrupted",
}


def _dispatch(args: argparse.Namespace) -> int:
    if getattr(args, "device", None) and args.verb in ("eval", "predict", "show", "train", "data"):
        from .engine.build import resolve_device

        resolve_device(args.device, "--device")  # refused by the option's name before any work
    if args.verb == "train":
        return _train(args)
    if args.verb == "eval":
        return _eval(args)
    if args.verb == "predict":
        return _predict(args)
    if args.verb == "data":
        return _data(args)
    if args.verb == "export":
        return _export(args)
    if args.verb == "show":
        return _show(args)
    if args.verb == "presets":
        return _presets(args)
    if args.verb == "runs":
        return _runs(args)
    if args.verb == "bench":
        from . import benchmarking

        return benchmarking.main(args.rest)
    if args.verb == "reproduce":
        if args.target == "synthetic":
            from .reproduce import synthetic

            return synthetic.main(args.rest)
        if args.target == "flow-ladder":
            from .reproduce import flow_ladder

            return flow_ladder.main(args.rest)
        from .reproduce import toy

        return toy.main(args.rest)
    return _info(args)


def _runs(args: argparse.Namespace) -> int:
    from .engine.run_folder import find_runs
    from .utils.paths import need_dir

    need_dir(args.folder, "folder")
    runs = find_runs(args.folder)
    if not runs:
        print(f"{args.folder}: no run folders (a run folder holds the config.yaml that meteornet train writes)")
        return 0
    rows = [("folder", "name", "model", "epochs", "best", "status")]
    for r in runs:
        best = "-" if r["best"] is None else f"{r['best_metric']} {r['best']:.4f}"
        rows.append((r["folder"], str(r["name"]), str(r["model"]), f"{r['epochs_done']}/{r['epochs']}", best,
                     r["status"] + (f" ({r['holder']})" if r["holder"] else "")))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]) - 1)]
    for row in rows:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths)) + "  " + row[-1])
    return 0


if __name__ == "__main__":
    sys.exit(main())
