"""Deployable networks: ``torch.export`` programs and ONNX files with the sampling and
grouping inside the graph.

The networks call the registered ops (``torch.ops.meteornet.*``), so ``torch.export``
captures them whole; an ExportedProgram runs with ``torch.export.load(path).module()``
after ``import meteornet`` (which registers the ops; their kernels live in it; no training
code is used), or with :func:`load_program`. :func:`export_onnx` translates the ops into standard ONNX operators
(:mod:`meteornet.deploy.onnx_ops`), so stock ONNX Runtime runs the file with no
custom-op library. Both take a dynamic batch size and number of points per frame; the
number of frames and of feature channels is the network's own.
"""

from __future__ import annotations

import contextlib

import os
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor, nn

if not hasattr(torch.export, "Dim") or not hasattr(torch.export.Dim, "AUTO"):  # pragma: no cover - old torch
    raise ImportError(f"meteornet.deploy needs torch >= 2.6 (torch.export.Dim.AUTO); this is torch {torch.__version__}")

from .inputs import Deployable, _check_inputs, example_inputs, fixed_points, input_names  # noqa: E402

__all__ = ["Deployable", "OnnxModel", "example_inputs", "export_onnx", "export_program", "input_names", "load_program"]


def __getattr__(name: str):
    if name == "OnnxModel":  # onnxruntime is imported when it is used
        from .onnx_model import OnnxModel

        return OnnxModel
    raise AttributeError(name)


def _dynamic(names: list[str], dynamic: bool, model: nn.Module):
    """Batch size and points per frame symbolic (the batch alone where the network takes one
    number of points per frame)."""
    if not dynamic:
        return None
    d = torch.export.Dim.AUTO
    dims = {0: d} if fixed_points(model) else {0: d, 2: d}
    return {k: dict(dims) for k in names}


def export_program(model: nn.Module, inputs: dict[str, Tensor], *, dynamic: bool = True) -> torch.export.ExportedProgram:
    """``torch.export`` of ``model`` (eval mode) on example ``inputs``
    (:func:`example_inputs`); ``dynamic``: batch size and points per frame symbolic (the
    program's ``range_constraints`` say the sizes it accepts). The program is traced from a copy
    with the BatchNorms folded into their linear layers (:func:`meteornet.nn.mlp.fold_batchnorm`:
    the same outputs, no weight arithmetic per call)."""
    from ..nn.mlp import fold_batchnorm

    wrapped = Deployable(fold_batchnorm(model))
    kwargs = _check_inputs(model, inputs)
    with torch.no_grad():
        return torch.export.export(wrapped, (), kwargs, dynamic_shapes=_dynamic(wrapped.names, dynamic, model))


def load_program(path: str | os.PathLike) -> torch.export.ExportedProgram:
    """An ExportedProgram written by ``meteornet export --format torch-export``."""
    from .. import ops  # noqa: F401 - the ops its graph calls

    return torch.export.load(str(path))


@dataclass
class OnnxExport:
    path: Path
    size_bytes: int
    inputs: list[str]


def export_onnx(model: nn.Module, inputs: dict[str, Tensor], path: str | os.PathLike, *, dynamic: bool = True,
                opset: int = 18, program: torch.export.ExportedProgram | None = None) -> OnnxExport:
    """An ONNX file of ``model`` with FPS, ball queries and kNN in standard operators
    (see :mod:`meteornet.deploy.onnx_ops`), written atomically to ``path`` (weights
    inside the file). ``program``: the model's :func:`export_program` on ``inputs`` when the
    caller has it already (else it is traced here)."""
    try:
        import onnxscript  # noqa: F401
    except ImportError:  # pragma: no cover - the deploy extra
        raise ImportError("ONNX export needs onnx and onnxscript: pip install 'meteornet[deploy]'") from None
    from ..utils.atomic import atomic_write
    from .onnx_ops import translations

    kwargs = _check_inputs(model, inputs)
    if program is None:
        program = export_program(model, inputs, dynamic=dynamic)
    names = list(kwargs)
    with torch.no_grad(), _torch_internal_notices():
        prog = torch.onnx.export(program, (), kwargs=kwargs, dynamo=True, custom_translation_table=translations(),
                                 opset_version=opset, input_names=names, output_names=["output"], verbose=False,
                                 optimize=False)
        _optimize(prog.model)
    from .onnx_model import add_metadata, metadata

    # what OnnxModel checks before it runs the file (ONNX cannot refuse too few points itself)
    proto = prog.model_proto  # (a fresh proto per access)
    add_metadata(proto, metadata(model, names, int(kwargs["points"].shape[2])))
    data = proto.SerializeToString()
    path = Path(path)
    atomic_write(path, lambda f: f.write(data))
    return OnnxExport(path, len(data), names)


def _optimize(model) -> None:
    """The exporter's optimisation of the graph (onnxscript's ``optimize_ir``: functions inlined,
    constants folded twice, unused nodes, functions and opsets removed, constants lifted to
    initializers, duplicates and common subexpressions merged, names fixed) without its pattern
    rewriter, which took two thirds of MeteorNet-seg-m's ONNX export over the block searches'
    graphs (its rules rewrite patterns of transformer and convolution networks that these graphs do
    not hold; the files run at the same speed in ONNX Runtime, docs/deploy.md)."""
    import onnx_ir.passes.common as cp
    from onnxscript.optimizer import fold_constants_ir

    cp.InlinePass()(model)
    for _ in range(2):
        fold_constants_ir(model, onnx_shape_inference=True)
        for p in (cp.RemoveUnusedNodesPass(), cp.RemoveUnusedFunctionsPass(), cp.RemoveUnusedOpsetsPass()):
            p(model)
    for p in (cp.RemoveUnusedNodesPass(), cp.LiftConstantsToInitializersPass(lift_all_constants=True, size_limit=0),
              cp.LiftSubgraphInitializersToMainGraphPass(), cp.DeduplicateInitializersPass(),
              cp.CommonSubexpressionEliminationPass(), cp.OutputFixPass(), cp.NameFixPass()):
        p(model)


@contextlib.contextmanager
def _torch_internal_notices():
    """Quiet two notices torch prints about its own internals on every export, which say nothing
    about the user's network: the ONNX exporter's "torchvision is not installed. Skipping
    torchvision::nms" (it registers translations for torchvision's ops where torchvision is
    installed) and the FutureWarning "isinstance(treespec, LeafSpec) is deprecated" that pickling a
    program's tree specs raises inside torch (from copyreg)."""
    import logging
    import warnings

    log = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\)`? is deprecated", category=FutureWarning)
            yield
    finally:
        log.setLevel(level)


def size_ranges(program: torch.export.ExportedProgram) -> dict[str, tuple[int, int | None]]:
    """The batch sizes and points per frame an ExportedProgram accepts: ``{"batch": (lo,
    hi), "points": (lo, hi)}`` (``hi`` None: unbounded; a fixed size gives ``(n, n)``)."""
    from torch.utils._sympy.numbers import IntInfinity

    node = next(n for n in program.graph.nodes if n.op == "placeholder" and n.name == "points")
    shape = node.meta["val"].shape
    out = {}
    for key, dim in (("batch", 0), ("points", 2)):
        s = shape[dim]
        if isinstance(s, int):
            out[key] = (s, s)
            continue
        vr = program.range_constraints[s.node.expr]
        hi = None if isinstance(vr.upper, IntInfinity) or vr.upper == float("inf") else int(vr.upper)
        # torch.export bounds a traced size below by 2 (it specialises 0 and 1); a size of 1
        # runs all the same (tested)
        out[key] = (1 if int(vr.lower) == 2 else int(vr.lower), hi)
    return out


def _save_program(program: torch.export.ExportedProgram, path: Path) -> int:
    import io

    from ..utils.atomic import atomic_write

    buf = io.BytesIO()
    with _torch_internal_notices():
        torch.export.save(program, buf)
    data = buf.getvalue()
    atomic_write(path, lambda f: f.write(data))
    return len(data)


FORMATS = ("torch-export", "onnx")


def export_checkpoint(checkpoint: str | os.PathLike, fmt: str, output: str | os.PathLike, *, num_points: int | None = None,
                      dynamic: bool = True, check: bool = True) -> dict:
    """``meteornet export``: the network of a training checkpoint as an ExportedProgram
    (``.pt2``) or an ONNX file, traced at ``num_points`` points per frame (default: as
    trained); with ``check``, the written file is run on a cloud of another size and
    compared with PyTorch. Returns what it wrote and measured."""
    from ..engine.predict import _points_per_frame
    from ..engine.run import load_run

    if fmt not in FORMATS:
        raise ValueError(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    run = load_run(checkpoint, "cpu")
    model = run.model.float().eval()
    fixed = fixed_points(model)
    if fixed and num_points not in (None, fixed):
        raise ValueError(f"{run.rc.model['name']} takes {fixed} point(s) per frame; --num-points {num_points} cannot be exported")
    n = fixed or num_points or _points_per_frame(run.rc)
    inputs = example_inputs(model, n)
    output = Path(output)
    info: dict = {"checkpoint": str(checkpoint), "format": fmt, "output": str(output), "model": run.rc.model["name"],
                  "inputs": input_names(model), "traced_points": n}
    program = export_program(model, inputs, dynamic=dynamic)
    info["accepts"] = size_ranges(program)
    if fmt == "torch-export":
        info["bytes"] = _save_program(program, output)
    else:
        info["bytes"] = export_onnx(model, inputs, output, dynamic=dynamic, program=program).size_bytes
    if check:
        lo, hi = info["accepts"]["points"]
        m = n + 37 if dynamic and (hi is None or n + 37 <= hi) else n
        x = example_inputs(model, m, batch=1, seed=1)
        with torch.no_grad():
            want = Deployable(model)(**x)
        if fmt == "torch-export":
            got = load_program(output).module()(**x)
        else:
            try:
                import onnxruntime  # noqa: F401
            except ImportError:
                info["check"] = "skipped: onnxruntime is not installed"
                return info
            from .onnx_model import OnnxModel

            got = torch.from_numpy(OnnxModel(output)(**x))
        info["check"] = {"points": m, "max_abs_diff": float((got.detach() - want).abs().max())}
    return info
