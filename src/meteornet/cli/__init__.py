"""Command-line interface: ``meteornet <verb> ...``.

``train`` / ``eval`` / ``predict`` / ``show`` / ``export`` run the engine
(:mod:`meteornet.cli.run_commands`); ``data``, ``presets``, ``runs`` and ``info`` the rest
(:mod:`meteornet.cli.other_commands`); ``reproduce`` the paper's tables; ``bench`` the side-by-side
benchmarks. :mod:`meteornet.cli.parser` builds the argument parser. Under
``torchrun --nproc_per_node=N -m meteornet train ...`` training uses DDP.

Every verb either works or stops with one line that names what is wrong (exit 1), and Ctrl-C
stops it with one line saying what is kept (exit 130).
"""

from __future__ import annotations

import argparse
import sys

from .parser import build_parser, parse


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = parse(build_parser(), argv)  # --help and --version end here, before torch is imported
    if args.verb in ("bench", "reproduce"):  # and a target's own --help (its parser needs no torch)
        from ..reproduce import options

        if options.wants_help(args.rest):
            options.parser("bench ops" if args.verb == "bench" else args.target).parse_args(args.rest)
    from .. import ops  # noqa: F401 - registers torch.ops.meteornet.* (see meteornet._started_as_the_command)

    if args.verb in ("bench", "reproduce", "train", "eval", "predict"):
        from ..utils import tune_malloc

        tune_malloc()
    import warnings

    shown = warnings.showwarning
    warnings.showwarning = _one_line(args.verb, shown)
    try:
        return _dispatch(args)
    except KeyboardInterrupt as stop:
        from ..engine.trainer import TrainingInterrupted
        from ..stream.predict import StreamInterrupted

        if isinstance(stop, (TrainingInterrupted, StreamInterrupted)):  # last.pt saved / the windows done written
            msg = str(stop)
        elif args.verb == "train":  # a second Ctrl-C: stopped at once
            msg = "stopped at once; the last checkpoint written before is kept (resume with --resume)"
        else:
            msg = INTERRUPTED.get(args.verb, "interrupted; nothing is half-written")
        print(f"meteornet {args.verb}: {msg}", file=sys.stderr)
        return 130
    except ImportError as err:  # an optional dependency missing: the package's own messages name the extra
        if "pip install" not in str(err):
            raise
        print(f"meteornet {args.verb}: error: {err}", file=sys.stderr)
        return 1
    except (ValueError, FileNotFoundError, FileExistsError, RuntimeError, OSError) as err:
        from ..config import ConfigError
        from ..engine.run_lock import RunFolderBusy
        from ..engine.trainer import NonFiniteLossError

        if isinstance(err, OSError) and not isinstance(err, (FileNotFoundError, FileExistsError)):
            # a path that cannot be written or read (permissions, a read-only or full disk)
            where = f" {err.filename}" if getattr(err, "filename", None) else ""
            print(f"meteornet {args.verb}: error: cannot use{where}: {err.strerror or err}", file=sys.stderr)
            return 1
        if isinstance(err, (ConfigError, NonFiniteLossError, RunFolderBusy, FileNotFoundError, FileExistsError)) or type(err) is ValueError:
            print(f"meteornet {args.verb}: error: {err}", file=sys.stderr)
            return 1
        raise
    finally:
        warnings.showwarning = shown


def _one_line(verb: str, shown):
    """``warnings.showwarning`` for a verb: the package's own warnings (a frame gap, a dataset's
    missing frames) as one line ``meteornet VERB: warning: ...``, without Python's source line;
    other libraries' as Python shows them."""
    import os

    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

    def show(message, category, filename, lineno, file=None, line=None):
        if os.path.abspath(str(filename)).startswith(here + os.sep):
            print(f"meteornet {verb}: warning: {message}", file=sys.stderr if file is None else file)
            return
        shown(message, category, filename, lineno, file, line)

    return show


#: what Ctrl-C leaves behind, per verb (every output is written atomically at its end)
INTERRUPTED = {
    "eval": "interrupted; nothing written",
    "predict": "interrupted; no output written (outputs are written whole at the end; --stream keeps the windows done)",
    "export": "interrupted; nothing written (the file is written whole at the end)",
    "show": "interrupted; nothing written",
    "data": "interrupted; every file written so far is complete, none half-written: run the same command again "
            "to go on (existing outputs are kept)",
    "reproduce": "interrupted; every run and table written so far is complete, none half-written",
    "bench": "interrupted",
}


def _dispatch(args: argparse.Namespace) -> int:
    from . import other_commands, run_commands

    if getattr(args, "device", None) and args.verb in ("eval", "predict", "show", "train", "data"):
        from ..engine.build import resolve_device

        resolve_device(args.device, "--device")  # refused by the option's name before any work
    verbs = {"train": run_commands.train, "eval": run_commands.evaluate, "predict": run_commands.predict,
             "export": run_commands.export, "show": run_commands.show, "data": other_commands.data,
             "presets": other_commands.presets, "runs": other_commands.runs, "info": other_commands.info,
             "pretrained": other_commands.pretrained}
    from ..utils.shipped import resolve_checkpoint

    for opt in ("checkpoint", "flow_checkpoint"):  # pretrained:NAME -> the shipped file, before any check of the path
        if isinstance(getattr(args, opt, None), str):
            setattr(args, opt, resolve_checkpoint(getattr(args, opt)))
    if args.verb in verbs:
        return verbs[args.verb](args)
    if args.verb == "bench":
        from .. import bench

        return bench.main(args.rest)
    from ..reproduce import flow_ladder, paper, synthetic, toy  # reproduce

    return {"synthetic": synthetic, "flow-ladder": flow_ladder, "toy": toy, "paper": paper}[args.target].main(args.rest)
