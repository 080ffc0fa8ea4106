"""What a careless user meets at the command line: one line that names the thing and the fix
(exit 1), never a traceback; Ctrl-C in every verb stops with one line and exit 130, leaving no
partial output. The messages are read from ``main()`` in this process (``run_cli``); the real
``meteornet`` process is started where only it shows the behaviour: an error through the console
entry, and every Ctrl-C (the version through it: tests/test_cli.py)."""

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from .cli_helpers import run_cli as cli
from .engine.helpers import TINY, tiny_overrides, untrained_checkpoint

REPO = Path(__file__).resolve().parents[1]


def process(*args, cwd=None, timeout=300) -> subprocess.CompletedProcess:
    """``python -m meteornet ARGS``: a real process."""
    return subprocess.run([sys.executable, "-m", "meteornet", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or REPO, timeout=timeout)


def one_line(r: subprocess.CompletedProcess, rc: int = 1) -> str:
    assert r.returncode == rc, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    return lines[0]


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return untrained_checkpoint(tmp_path_factory.mktemp("cli"))


def test_devices_are_named_as_the_user_wrote_them(tmp_path, ckpt):
    path, frames = ckpt
    preset, over = TINY["seg"]
    msg = one_line(cli("train", "--preset", preset, "--out", tmp_path / "r", *tiny_overrides("seg"), "train.device=gpu"))
    assert "train.device=gpu is not a device meteornet runs on: use auto, cpu, cuda or cuda:N" in msg
    assert not (tmp_path / "r").exists()
    msg = one_line(cli("predict", "--checkpoint", path, "--input", *frames, "--output", tmp_path / "p.npz", "--device", "gpu"))
    assert "--device gpu is not a device" in msg
    msg = one_line(cli("train", "--preset", preset, "--device", "tpu", *tiny_overrides("seg")))
    assert "--device tpu is not a device" in msg
    if not torch.cuda.is_available():
        msg = one_line(cli("predict", "--checkpoint", path, "--input", *frames, "--output", tmp_path / "p.npz",
                           "--device", "cuda"))
        assert "--device cuda asks for CUDA, which is not available here" in msg and "train.device" not in msg


def test_a_split_that_is_not_one_is_refused_with_the_choices(tmp_path, ckpt):
    path, _ = ckpt
    r = cli("show", "--checkpoint", path, "--output", tmp_path / "q.png", "--split", "tst")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "invalid choice: 'tst' (choose from" in r.stderr and "'test'" in r.stderr


@pytest.mark.skipif(not Path("/sys").is_dir(), reason="needs Linux's /sys (a folder no one can create files in)")
def test_outputs_that_cannot_be_written_are_refused_before_the_work(ckpt):
    path, frames = ckpt
    for verb in (["predict", "--checkpoint", path, "--input", *frames, "--output", "/sys/x.npz"],
                 ["eval", "--checkpoint", path, "--output", "/sys/v.json"],
                 ["export", path, "/sys/s.pt2", "--format", "torch-export"]):
        msg = one_line(cli(*verb))
        assert "cannot write in /sys" in msg, msg


def test_files_that_are_not_what_their_suffix_says(tmp_path, ckpt):
    path, frames = ckpt
    fake = tmp_path / "fake.mcap"
    fake.write_bytes(b"this is not an mcap file")
    msg = one_line(cli("predict", "--stream", "--checkpoint", path, "--input", fake, "--output", tmp_path / "s.npz"))
    assert f"{fake} is not an MCAP file: it starts with b'this is '" in msg
    binf = tmp_path / "f0.bin"
    shutil.copy(frames[0], binf)  # a NumPy file renamed to .bin
    msg = one_line(cli("predict", "--checkpoint", path, "--input", binf, frames[1], frames[2], "--output", tmp_path / "p.npz"))
    assert "a .bin is raw float32 points, but this file is a NumPy .npy file" in msg
    msg = one_line(cli("data", "check", "synthia", frames[0]))
    assert f"folder {frames[0]} is a file; expected a folder" in msg
    assert not (tmp_path / "p.npz").exists() and not (tmp_path / "s.npz").exists()


def test_version_and_help():
    from meteornet import __version__

    r = cli("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"meteornet {__version__}"
    import argparse

    from meteornet.cli.parser import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for verb, p in sub.choices.items():  # every option of every verb says what it is
        for action in p._actions:
            if action.option_strings and action.dest != "help":
                assert action.help, f"meteornet {verb} {action.option_strings[0]} has no help text"
    assert "--dry-run" in cli("train", "--help").stdout


@pytest.mark.slow
def test_an_error_through_the_real_process_is_one_line(ckpt):
    """The console entry adds nothing to main()'s one line: no traceback, exit 1."""
    path, frames = ckpt
    msg = one_line(process("predict", "--checkpoint", path, "--input", *frames, "--output", path.parent / "x.npz",
                           "--device", "gpu"))
    assert "--device gpu is not a device" in msg


def test_what_show_and_predict_say_they_wrote(tmp_path, ckpt):
    path, frames = ckpt
    r = cli("predict", "--checkpoint", path, "--input", *frames, "--output", tmp_path / "p.ply")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"wrote {tmp_path / 'p.ply'}: the newest frame's 64 points, each with its predicted " \
                               "class (label; class names in the header)"


# ----------------------------------------------------------------------------- Ctrl-C

# runs the real CLI in a subprocess and sends it a real SIGINT from inside the named function,
# at a deterministic moment of the work
SIGINT_AT = r"""
import os, signal, sys, importlib
module, name = sys.argv[1], sys.argv[2]
mod = importlib.import_module(module)
real = getattr(mod, name)
def interrupted(*a, **k):
    os.kill(os.getpid(), signal.SIGINT)
    import time
    time.sleep(30)  # the signal's KeyboardInterrupt comes first
    return real(*a, **k)
setattr(mod, name, interrupted)
from meteornet.cli import main
sys.exit(main(sys.argv[3:]))
"""


def ctrl_c(module: str, name: str, *args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", SIGINT_AT, module, name, *map(str, args)], capture_output=True,
                          text=True, cwd=REPO, timeout=300)


@pytest.mark.slow
def test_ctrl_c_in_every_verb_is_one_line_and_exit_130(tmp_path, ckpt):
    path, frames = ckpt
    cases = [
        ("meteornet.engine.evaluate", "evaluate", ["eval", "--checkpoint", path, "--output", tmp_path / "m.json"],
         "meteornet eval: interrupted; nothing written", tmp_path / "m.json"),
        ("meteornet.engine.predict", "predict", ["predict", "--checkpoint", path, "--input", *frames,
                                                 "--output", tmp_path / "p.npz"],
         "meteornet predict: interrupted; no output written", tmp_path / "p.npz"),
        ("meteornet.deploy", "export_program", ["export", path, tmp_path / "s.pt2", "--format", "torch-export"],
         "meteornet export: interrupted; nothing written", tmp_path / "s.pt2"),
        ("meteornet.reproduce.toy", "train_one", ["reproduce", "toy", "--epochs", "1", "--grids", "1",
                                                  "--out", tmp_path / "toy"],
         "meteornet reproduce: interrupted; every run and table written so far is complete", tmp_path / "toy" / "toy_table.md"),
    ]
    for module, name, args, said, output in cases:
        msg = one_line(ctrl_c(module, name, *args), rc=130)
        assert msg.startswith(said), msg
        assert not output.exists(), output
        assert not any(p.name.endswith((".tmp", ".part")) for p in tmp_path.rglob("*")), list(tmp_path.rglob("*"))


@pytest.mark.slow
def test_ctrl_c_in_data_prepare_keeps_what_is_complete(tmp_path):
    """Two workers preparing files: a SIGINT to the whole process group (as a terminal sends)
    stops it with one line; every output present is complete, and the same command goes on."""
    from .data.test_msr_action import make_raw  # files in MSRAction3D's raw format

    raw = make_raw(tmp_path / "raw", subjects=tuple(range(1, 11)), frames=40)
    out = tmp_path / "out"
    args = [sys.executable, "-m", "meteornet", "data", "prepare", "msr_action", "--raw", str(raw), "--out", str(out),
            "--workers", "2"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            start_new_session=True)
    import time

    t0 = time.monotonic()
    while not (out.exists() and any(out.rglob("*.npz"))) and time.monotonic() - t0 < 120 and proc.poll() is None:
        time.sleep(0.01)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    if proc.returncode == 0:
        pytest.skip("the preparation finished before the signal arrived")
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("meteornet data: interrupted; every file")
    assert not any(p.name.endswith(".tmp") for p in out.rglob("*"))
    r = subprocess.run(args, capture_output=True, text=True, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[0].endswith(", 0 failed") and "skipped" in r.stdout


def test_an_ouster_recording_without_ouster_sdk_is_one_line_naming_the_extra(tmp_path, ckpt):
    """ouster-sdk lives in an environment of its own (it pins rosbags 0.9): here it is absent, and
    every verb that reads an .osf / .pcap says so in one line, naming the extra and why apart."""
    try:
        import ouster.sdk  # noqa: F401
        pytest.skip("ouster-sdk is installed here")
    except ImportError:
        pass
    path, _ = ckpt
    real = REPO / "tests" / "data" / "real"
    for rec in (real / "ouster_os0_10scans" / "osf_fw_3.2_10scans.osf",
                real / "ouster_os1_128_pcap" / "OS-1-128_v2.3.0_1024x10_lb_n3_first_scan.pcap"):
        for args in (("predict", "--stream", "--checkpoint", path, "--input", rec, "--output", tmp_path / "o.npz"),
                     ("show", "--input", rec, "--output", tmp_path / "o.png")):
            msg = one_line(cli(*args))
            assert msg.startswith(f"meteornet {args[0]}: error: reading Ouster OSF / pcap files needs ouster-sdk: "
                                  "pip install 'meteornet[ouster]' (in an environment of its own"), msg
    assert not (tmp_path / "o.npz").exists() and not (tmp_path / "o.png").exists()
