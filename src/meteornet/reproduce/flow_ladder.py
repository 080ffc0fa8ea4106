"""``meteornet reproduce flow-ladder``: does a scene-flow network learn, rung by rung?

Each rung is a short training run of one network (FlowNet3D by default) through the same
engine as ``meteornet train``, on generated scenes of increasing difficulty, scored on its
test split against the zero-flow baseline of the same scenes; a rung passes when the
network's EPE is at most ``margin`` x zero flow's:

* ``a``: the whole scene translated (the sensor moves, nothing else does), the *same*
  surface points in both frames: exact correspondences exist;
* ``b``: the same motion, every frame sampled anew (no point recurs, as with a sensor);
* ``c``: one moving object over static ground, no sensor motion;
* ``d``: the preset's own data (objects moving, the sensor moving).

Every rung starts from a preset (default ``flow-synthetic-quick``) and overrides only
``data.params`` (further dotted overrides apply to every rung); the preset's thousands of
training scenes, against test scenes never seen, make what is measured learning, not
memorising. Runs are kept in
``OUT/<rung>/``; a finished run is read back. Writes ``OUT/ladder.md`` (atomically).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from ..config import as_run_config, resolve_config
from ..engine.trainer import fit
from ..utils.atomic import atomic_write_text
from . import options
from .flow_baselines import zero_flow_metrics

#: data.params overrides of every rung (on top of the preset's own data.params)
RUNGS: dict[str, dict] = {
    "a": {"max_speed": 0.0, "max_accel": 0.0, "max_yaw": 0.0, "ego_yaw": 0.0, "resample": False},
    "b": {"max_speed": 0.0, "max_accel": 0.0, "max_yaw": 0.0, "ego_yaw": 0.0},
    "c": {"num_objects": [1, 1], "ego_speed": 0.0, "ego_yaw": 0.0},
    "d": {},
}
DESCRIBE = {
    "a": "scene translated, same points",
    "b": "scene translated, points re-sampled",
    "c": "one moving object, static ground",
    "d": "the preset's scenes",
}


def _overrides(rung: str) -> list[str]:
    return [f"data.params.{k}={json.dumps(v)}" for k, v in RUNGS[rung].items()]


def rung_config(rung: str, preset: str, out: Path, extra: list[str]) -> dict:
    if rung not in RUNGS:
        raise ValueError(f"unknown rung {rung!r}; the rungs are {', '.join(RUNGS)}")
    return resolve_config(preset=preset, overrides=[*_overrides(rung), *extra, f"name=ladder-{rung}", f"out_dir={out}"])


def run_rung(rung: str, preset: str, out: Path, extra: list[str], margin: float) -> dict:
    folder = out / rung
    cfg = rung_config(rung, preset, folder, extra)
    done = folder / "results.json"
    res = json.loads(done.read_text()) if done.exists() else fit(cfg, resume=(folder / "last.pt").exists())
    rc = as_run_config(cfg)
    zero = zero_flow_metrics(rc)
    epe, z = res["metrics"]["epe"], zero["epe"]
    return {"rung": rung, "model": rc.model["name"], "epe": epe, "zero_epe": z,
            "ratio": epe / z if z > 0 else float("inf"), "passed": epe <= margin * z, "train_seconds": res["train_seconds"],
            "metrics": res["metrics"]}


def table(rows: list[dict], preset: str, margin: float) -> str:
    lines = [f"Scene-flow learning ladder on `{preset}` (pass: EPE <= {margin} x zero flow's); "
             "`meteornet reproduce flow-ladder`.", "",
             "| rung | scenes | model | EPE m | zero-flow EPE m | ratio | Acc(0.05/5%) % | train s | passed |",
             "|---|---|---|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        lines.append(f"| {r['rung']} | {DESCRIBE[r['rung']]} | {r['model']} | {r['epe']:.3f} | {r['zero_epe']:.3f} | "
                     f"{r['ratio']:.2f} | {100 * r['metrics']['acc_strict']:.1f} | {r['train_seconds']:.0f} | "
                     f"{'yes' if r['passed'] else 'NO'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = options.parser("flow-ladder")
    args = ap.parse_args(argv)
    rungs = [r.strip() for r in args.rungs.split(",") if r.strip()]
    bad = [r for r in rungs if r not in RUNGS]
    if bad:
        ap.error(f"unknown rung(s) {', '.join(bad)}; the rungs are {', '.join(RUNGS)}")
    out = Path(args.out)
    rows = []
    t0 = time.perf_counter()
    for r in rungs:
        print(f"== rung {r}: {DESCRIBE[r]}", flush=True)
        rows.append(run_rung(r, args.preset, out, args.overrides, args.margin))
    text = table(rows, args.preset, args.margin)
    atomic_write_text(out / "ladder.md", text)
    print(f"\n{text}\n({time.perf_counter() - t0:.0f} s; written to {out / 'ladder.md'})", flush=True)
    return 0 if all(r["passed"] for r in rows) else 1
