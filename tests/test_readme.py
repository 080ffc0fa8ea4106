"""The README's Python examples run as they are written (in a scratch folder)."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_the_readme_has_python_examples():
    assert len(BLOCKS) >= 3


@pytest.mark.parametrize("code", BLOCKS, ids=[f"block{i}" for i in range(len(BLOCKS))])
def test_readme_python_block_runs(code, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exec(compile(code, str(README), "exec"), {"__name__": "__readme__"})


# ----------------------------------------------------------------------------- shell lines

SHELL = re.findall(r"```bash\n(.*?)```", README.read_text(), flags=re.S)


def _commands() -> list[list[str]]:
    """The arguments of every `meteornet ...` command in the README's shell blocks (also after
    `&&` and `torchrun ... -m`), comments removed."""
    import shlex

    from meteornet.cli.parser import build_parser

    verbs = set(next(a for a in build_parser()._actions if hasattr(a, "choices") and a.choices).choices) | {"--version"}
    out = []
    for block in SHELL:
        for line in block.splitlines():
            line = line.split(" # ")[0].split("   #")[0].strip()
            if not line:
                continue
            for part in line.split("&&"):
                words = shlex.split(part)
                for i, w in enumerate(words[:-1]):
                    if w == "meteornet" and words[i + 1] in verbs:
                        out.append(words[i + 1:])
                        break
    return out


COMMANDS = _commands()


def test_the_readme_has_command_lines():
    assert len(COMMANDS) >= 20 and ["data", "check", "synthia", "data/synthia"] in COMMANDS


@pytest.mark.parametrize("args", COMMANDS, ids=[" ".join(a)[:60] for a in COMMANDS])
def test_every_readme_command_line_is_one_the_cli_takes(args):
    from meteornet.cli.parser import build_parser, parse

    try:
        parse(build_parser(), list(args))
    except SystemExit as e:  # argparse's error: an invalid choice, a missing or unknown option
        if e.code == 0:  # --version / --help print and exit 0
            return
        pytest.fail(f"`meteornet {' '.join(args)}` is refused by the command line (exit {e.code})")


RUNNABLE = [a for a in COMMANDS if a[0] in ("--version", "presets", "info", "runs")
            or (a[0] == "train" and "--preset" in a and "--resume" not in a)]


@pytest.mark.parametrize("args", RUNNABLE, ids=[" ".join(a)[:60] for a in RUNNABLE])
def test_readme_command_lines_that_need_no_data_run(args, tmp_path):
    """Lines that need no data or trained run run as written, through ``main()`` as the console
    script calls it (training lines as --dry-run: the configuration resolves and the model
    builds; nothing is written)."""
    from .cli_helpers import run_cli

    run = [*args, "--dry-run"] if args[0] == "train" and "--dry-run" not in args else list(args)
    r = run_cli(*run, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "runs").exists()
