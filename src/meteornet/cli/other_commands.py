"""The verbs around the runs: data (prepare, check, export, flow), presets, runs, info."""

from __future__ import annotations

import argparse
import os
import sys


def info(_: argparse.Namespace) -> int:
    import platform

    import numba
    import numpy
    import torch

    from .. import __version__

    print(f"meteornet {__version__}")
    print(f"python {platform.python_version()}, torch {torch.__version__}, numpy {numpy.__version__}, numba {numba.__version__}")
    print(f"torch threads {torch.get_num_threads()}, numba threads {numba.config.NUMBA_NUM_THREADS}")
    print(f"CUDA available: {torch.cuda.is_available()}")
    from ..ops import _backend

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


def data(args: argparse.Namespace) -> int:
    from ..data.registry import checker, preparer

    if args.action == "export":
        from ..config import DataConfig
        from ..data.real import export
        from ..data.registry import build_dataset

        cfg = DataConfig(name=args.dataset, params={"num_points": args.points}, cache="none", data_seed=args.seed,
                         **{f"{args.split}_size": args.size})
        if args.dataset == "synthetic_action":
            from ..data.generated.synthetic_action import ActionConfig, SyntheticAction

            ds = SyntheticAction(args.split, args.size, args.seed, ActionConfig(num_frames=args.frames, num_points=args.points))
            files = export.export_action_to_msr(ds, args.out, args.split)
        else:
            files = export.export_flow(build_dataset(cfg, args.split, args.frames), args.out, args.split)
        print(f"wrote {len(files)} files to {args.out}")
        return 0
    if args.action == "generate":
        import time

        from ..data.generated.lidar_files import generate_lidar

        t0 = time.perf_counter()
        s = generate_lidar(args.out, args.sensor, args.frames, args.seed, args.slices)
        dt = time.perf_counter() - t0
        print(f"wrote {s['frames']} {args.sensor} frames ({min(s['points']):,}-{max(s['points']):,} points each) as "
              f"{s['files']} files to {args.out} in {dt:.1f} s ({s['frames'] / dt:.2f} frames/s)")
        return 0
    if args.action == "flow":
        from ..engine.offline_flow import backward_flow_synthia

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
        s = preparer(args.dataset)(args.raw, args.out, workers=args.workers, **extra)
        print(s.report())
        return 1 if s.failed else 0
    if args.allow_pickle and args.dataset not in ("msr_action", "ntu"):
        print(f"--allow-pickle applies to msr_action and ntu only, not {args.dataset}", file=sys.stderr)
        return 2
    from ..utils.paths import need_dir

    need_dir(args.folder, "folder")
    if args.axes and args.dataset != "hplflownet":
        print(f"--axes applies to hplflownet only, not {args.dataset}", file=sys.stderr)
        return 2
    kw = {"allow_pickle": True} if args.allow_pickle else {}
    if args.axes:
        kw["axes"] = args.axes
    problems = checker(args.dataset)(args.folder, **kw)
    for p in problems:
        print(p)
    print(f"{args.folder}: {'OK' if not problems else f'{len(problems)} problem(s)'}")
    return 1 if problems else 0


def presets(_: argparse.Namespace) -> int:
    from ..config import list_presets, read_preset

    for name in list_presets():
        p = read_preset(name)
        print(f"{name:32s} task={p.get('task')}, model={p.get('model', {}).get('name')}, data={p.get('data', {}).get('name')}, "
              f"frames={p.get('num_frames')}")
    return 0


def pretrained(args: argparse.Namespace) -> int:
    from ..utils.shipped import PREFIX, manifest, shipped_path

    if args.path:
        print(shipped_path(args.path))
        return 0
    for name, m in sorted(manifest().items()):
        print(f"{PREFIX}{name}: {m['model']}, task {m['task']}, {m['frames']} frame(s)"
              + (f", classes {', '.join(m['classes'])}" if m.get("classes") else "") + f", {m['parameters']:,} parameters")
        print(f"  inputs: {m['inputs']}")
        print(f"  trained: {m['command']} (preset {m['preset']}, seed {m['seed']}; {m['train_time']}); {m['own_test']}")
        # labelled scans (eval --labelled); scans with known poses; a scan's own ground plane (segmentation)
        for real in (m.get("real"), m.get("real_poses"), m.get("real_ground")):
            if not real:
                continue
            for row, figs in real.items():
                if isinstance(figs, dict):
                    print(f"  real data, {row}: " + ", ".join(f"{k} {v}" for k, v in figs.items()))
            print(f"  measured on {real['data']}: {real['command']}")
        if m.get("note"):
            print(f"  note: {m['note']}")
    return 0


def runs(args: argparse.Namespace) -> int:
    from ..engine.runs import find_runs
    from ..utils.paths import need_dir

    if args.folder is None:
        args.folder = "runs"
        if not os.path.isdir("runs"):
            print("runs: no run folders yet (meteornet train writes them under runs/)")
            return 0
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
