"""The argument parser of ``meteornet`` (every verb, option and help text)."""

from __future__ import annotations

import argparse


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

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
    e.add_argument("--labelled", metavar="PATH", help="score on real labelled scans instead of the run's dataset: an "
                   "Argoverse 2 log with flow_labels.feather (or a folder of them), KITTI LiDAR scene-flow pairs "
                   "(*.npz with pc1, pc2, flow: the weakly supervised rigid scene-flow release), or SemanticKITTI "
                   "sequences (velodyne/, labels/, poses.txt) for a segmentation network; see --format")
    e.add_argument("--format", choices=("auto", "av2", "kitti-sf", "semantickitti"), default="auto",
                   help="--labelled: the format of the scans (default: told from the files)")
    e.add_argument("--tiling", choices=("auto", "on", "off"), default="auto",
                   help="--labelled: scans far wider than the training frames run in tiles of the trained extent (auto)")
    e.add_argument("--ignore-extent", action="store_true", help="--labelled: run scans whole whatever their extent")
    e.add_argument("--refine", action="store_true", help="--labelled scene flow: also score the network's flow refined by "
                   "rigid motions (the ego motion fitted and polished by ICP on the scans, then each moving group's)")
    e.add_argument("--split", choices=["train", "val", "test"], help="the split to evaluate (default: the run's eval.split)")
    e.add_argument("--batch-size", type=int, help="samples per batch (default: the run's eval or training batch size)")
    e.add_argument("--data-root", help="a prepared real dataset folder, in place of the checkpoint's")
    e.add_argument("--device", default="auto", help="auto (default: CUDA if available), cpu, cuda or cuda:N")
    e.add_argument("--output", help="also write the metrics to this JSON file")
    e.add_argument("--bf16", action="store_true", help="run the forward under bfloat16 autocast (to measure its accuracy change)")
    e.add_argument("--backward-flow", choices=["given", "icp", "zero"], default="given",
                   help="scene flow with chained-flow grouping: the dataset's backward flows (default), each frame's "
                        "estimated by ICP onto the frame before it (an odometry from the clouds alone), or none")
    p = sub.add_parser("predict", help="run a checkpoint on point files (one per frame, oldest first)")
    p.add_argument("--checkpoint", required=True, help="a checkpoint of a run (e.g. runs/NAME/best.pt)")
    p.add_argument("--input", required=True, nargs="+", help=".npy/.npz/.bin/.txt/.pcd/.ply/.las files, one per frame (with --sequence one file holding the whole "
                   "sequence); with --stream one recording")
    p.add_argument("--output", required=True, help="an .npz file for the predictions (with class names), or a .ply "
                   "(segmentation: the newest frame's points with a label property; scene flow: the reference frame's "
                   "points with flow_x/y/z) for any point-cloud viewer; with --stream a .npz (written at the end, or "
                   "at Ctrl-C with the windows done) or a new folder that receives one file per window as it is done")
    p.add_argument("--num-points", type=int, help="points per frame fed to the model (default: as in training)")
    p.add_argument("--sequence", action="store_true", help="--input is one .npy / .npz holding a whole sequence "
                   "(T, N, 3+); without it a 3-D array is one organised frame (H, W, 3+), e.g. a range image's points")
    p.add_argument("--backward-flow", nargs="+", metavar="FILE",
                   help="chained-flow models: the backward scene flow (N, 3) of each frame after the oldest, oldest "
                        "first (.npy, or .npz with backward_flow); a scene-flow model needs none for its last frame")
    p.add_argument("--flow-checkpoint", help="chained-flow models: a two-frame scene-flow checkpoint that estimates "
                                             "the backward flow instead (saved in the output as backward_flow_<t>)")
    p.add_argument("--icp-backward-flow", action="store_true",
                   help="chained-flow models: estimate each frame's backward flow as the rigid motion ICP finds onto "
                        "the frame before (the default of a network trained with data.backward_flow=icp)")
    p.add_argument("--device", default="auto", help="auto (default: CUDA if available), cpu, cuda or cuda:N")
    p.add_argument("--tiling", choices=("auto", "on", "off"), default="auto",
                   help="frames spanning far more (over 2x) than the network's training frames run in tiles of the "
                        "trained extent, each resampled, the output carried back to every point (auto, the default); "
                        "on: always tiles; off: never, and such frames are refused")
    p.add_argument("--ignore-extent", action="store_true", help="run frames whose extent is far from the training "
                   "frames' whole all the same (the answer is outside the network's training distribution)")
    p.add_argument("--refine", action="store_true", help="two-frame scene-flow networks: refine the flow by rigid motions "
                   "measured on the two frames (the static world's by ICP, then each moving group's); the network's own "
                   "is kept as flow_network (with --stream: every window's, flow_network_<i>)")
    p.add_argument("--stream", action="store_true", help="--input is one recording (a folder of frames, a ROS 1 / ROS 2 "
                   "bag, an MCAP file, an Ouster .osf / .pcap, an Argoverse 2 log): push its frames one by one, an "
                   "output per window (into a .npz, or a folder of one file per window)")
    add_reader_options(p, "--stream")
    p.add_argument("--strict", action="store_true", help="--stream: stop at a frame that cannot be read or holds no "
                   "valid point (default: skip it with a warning, the window starting again after it)")
    p.add_argument("--frame-format", choices=("npz", "ply"), default="npz", help="--stream into a folder: one .npz per "
                   "window (default), or a .ply of its points with the labels (and their class colours) or the flow")
    w = sub.add_parser("show", help="pictures of a run's predictions on its data (a Rerun recording .rrd, or PNG / GIF), "
                                    "or of recordings side by side")
    w.add_argument("--checkpoint", help="a checkpoint of a seg or flow run (e.g. runs/NAME/best.pt); without one, "
                                        "show draws the frame --index of every --input side by side from above (.png)")
    w.add_argument("--output", required=True, help=".rrd (open with `rerun FILE`), .png (one sample) or .gif (every sample)")
    w.add_argument("--split", default="test", choices=["train", "val", "test"], help="the split to draw (default: test)")
    w.add_argument("--input", action="append", help="draw a recording instead of the run's data (as predict --stream "
                   "--input: a folder of frames, a bag, an MCAP / OSF / pcap file, an AV2 log); --index / --count then "
                   "count its windows. Without --checkpoint: repeat it to draw several recordings side by side")
    w.add_argument("--extent", type=float, help="draw the points within this many metres of the sensor in x and y "
                   "(default: the 0.5th to 99.5th percentile of the points, so a stray return does not shrink the scene)")
    w.add_argument("--index", type=int, default=0, help="the first sample of the split")
    w.add_argument("--count", type=int, help="consecutive samples, one frame each (seg: the newest frame; flow: the "
                                             "reference frame); default 4, and 1 for a .png, which holds one")
    w.add_argument("--view", choices=("bev", "perspective"), default="bev",
                   help="bev: from above (default); perspective: a 3D view from 28 degrees above")
    w.add_argument("--device", default="cpu", help="cpu (default), cuda, cuda:N or auto")
    w.add_argument("--refine", action="store_true", help="--checkpoint and --input, a two-frame scene-flow network: draw "
                   "its flow refined by rigid motions on the two frames (as predict --refine)")
    add_reader_options(w, "--input")
    x = sub.add_parser("export", help="a checkpoint's network as a torch.export program (.pt2) or an ONNX file, "
                                      "sampling and grouping inside the graph")
    x.add_argument("checkpoint")
    x.add_argument("output", help="the file to write (.pt2 for torch-export, .onnx for onnx)")
    x.add_argument("--format", required=True, choices=("torch-export", "onnx"),
                   help="torch-export: a .pt2 program (torch.export); onnx: standard ONNX operators")
    x.add_argument("--num-points", type=int, help="points per frame of the example traced (default: as in training)")
    x.add_argument("--static", action="store_true", help="fixed batch size 2 and points per frame (default: both dynamic)")
    x.add_argument("--no-check", action="store_true", help="do not run the written file against PyTorch")
    sub.add_parser("presets", help="list the shipped training presets")
    d = sub.add_parser("data", help="prepare a real dataset from its raw files, check a prepared folder, or generate one")
    dsub = d.add_subparsers(dest="action", required=True)
    dp = dsub.add_parser("prepare", help="raw files -> prepared folder (parallel, resumable, atomic)")
    from ..data.registry import CHECK_NAMES, PREPARE_NAMES

    dp.add_argument("dataset", choices=PREPARE_NAMES)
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
    dx.add_argument("--out", required=True, help="the folder to write (the real dataset's layout)")
    dx.add_argument("--split", default="train", choices=["train", "val", "test"], help="the split to write (default: train)")
    dx.add_argument("--size", type=int, default=140, help="sequences (synthetic_action: a multiple of 14)")
    dx.add_argument("--frames", type=int, default=12, help="frames per sequence (synthetic_flow: 2 -> FlyingThings3D, 4 -> KITTI)")
    dx.add_argument("--points", type=int, default=512, help="points per frame (default 512)")
    dx.add_argument("--seed", type=int, default=0, help="which generated dataset (default 0)")
    dg = dsub.add_parser("generate", help="write a simulated LiDAR drive as KITTI-style files (.bin, .label, flow, poses)")
    dg.add_argument("dataset", choices=["lidar"])
    dg.add_argument("--out", required=True, help="a new or empty folder (nothing is overwritten)")
    dg.add_argument("--sensor", default="hdl64", help="hdl64 (default), vlp16 or os128")
    dg.add_argument("--frames", type=int, default=10, help="revolutions (10 Hz; default 10)")
    dg.add_argument("--seed", type=int, default=0, help="which street (default 0)")
    dg.add_argument("--slices", type=int, default=16, help="azimuth slices of the rolling shutter (1: none; default 16)")
    df = dsub.add_parser("flow", help="estimate the backward flow chained-flow grouping needs (the paper's off-line step)")
    df.add_argument("dataset", choices=["synthia"])
    df.add_argument("--checkpoint", required=True, help="a two-frame scene-flow checkpoint (e.g. flownet3d)")
    df.add_argument("--root", required=True, help="the prepared folder")
    df.add_argument("--out", required=True, help="the flow folder (data.params.flow_root); existing files are kept")
    df.add_argument("--points", type=int, help="points per frame fed to the model (default: as in training)")
    df.add_argument("--device", default="auto", help="auto (default: CUDA if available), cpu, cuda or cuda:N")
    dc = dsub.add_parser("check", help="report every problem of a prepared folder, with its file")
    dc.add_argument("dataset", choices=CHECK_NAMES)
    dc.add_argument("folder")
    dc.add_argument("--allow-pickle", action="store_true",
                    help="msr_action / ntu: read the released code's pickled point_clouds / data files (only for files you trust)")
    dc.add_argument("--axes", choices=("camera", "ego"), help="hplflownet: the axes of the points, as data.params.axes "
                    "(camera: x right, y down, z forward, the default; ego: x forward, y left, z up)")
    b = sub.add_parser("bench", help="side-by-side benchmarks (ops: geometric ops vs peer libraries)")
    b.add_argument("target", choices=["ops"])
    b.add_argument("rest", nargs=argparse.REMAINDER, help="options of the benchmark (see `meteornet bench ops --help`)")
    r = sub.add_parser("reproduce", help="reproduce a table (toy: grids versus point clouds; synthetic: the three tasks; "
                       "flow-ladder: does a scene-flow network learn; paper: the paper's tables on the real datasets)")
    r.add_argument("target", choices=["toy", "synthetic", "flow-ladder", "paper"])
    r.add_argument("rest", nargs=argparse.REMAINDER, help="options (see `meteornet reproduce toy --help`)")
    sub.add_parser("info", help="versions, threads and backends")
    pt = sub.add_parser("pretrained", help="the networks shipped inside the package: task, frames, inputs, how they "
                        "were trained and their figures on real data (every --checkpoint takes pretrained:NAME)")
    pt.add_argument("--path", metavar="NAME", help="print the checkpoint file of NAME")
    rn = sub.add_parser("runs", help="list the run folders below a folder: preset, model, epochs, best metric, status")
    rn.add_argument("folder", nargs="?", help="where to look (default: runs)")
    return ap


def parse(ap: argparse.ArgumentParser, argv: list[str]) -> argparse.Namespace:
    """``argv`` parsed; dotted overrides may stand anywhere on the line, also after an option
    (argparse's intermixed parsing does not support subcommands, so leftovers that are
    overrides join them)."""
    args, extra = ap.parse_known_args(argv)
    if extra:
        if hasattr(args, "overrides") and all("=" in x and not x.startswith("-") for x in extra):
            args.overrides = [*args.overrides, *extra]
        else:
            ap.error("unrecognized arguments: " + " ".join(extra))
    return args


def add_reader_options(p: argparse.ArgumentParser, when: str) -> None:
    """The options of the recording readers (:func:`meteornet.sources.open_source`), the same in
    every verb that reads recordings; ``when``: the option they go with, for the help."""
    p.add_argument("--topic", help=f"{when} from a bag / MCAP file: the sensor_msgs/PointCloud2 topic (default: the only one)")
    p.add_argument("--bin-fields", choices=("kitti", "nuscenes", "lyft", "xyz"),
                   help="the columns of raw .bin frames: kitti (x, y, z, reflectance: the default), nuscenes / lyft "
                        "(x, y, z, intensity, ring), xyz; without it nuScenes' LIDAR_TOP/*.pcd.bin are read as nuscenes "
                        "and a file whose values do not fit KITTI's is refused, naming the layouts that fit")
    p.add_argument("--glob", metavar="PATTERN", help=f"{when} from a folder: the files that are frames, e.g. "
                   "'points_*.npy' of an Open3D-ML folder that also holds labels_*.npy (default: every point file)")
    p.add_argument("--metadata", help=f"{when} from an Ouster .pcap: its sensor metadata json (default: the one beside it)")
    p.add_argument("--keep-invalid", action="store_true", help=f"{when}: keep points with NaN / inf coordinates or at "
                   "the origin (a sensor's 'no return'), which are otherwise dropped and counted")
    p.add_argument("--normalize-intensity", action="store_true", help=f"{when}: intensity divided by the sensor's range "
                   "(e.g. 255), to 0..1 as KITTI's reflectance")
