"""``meteornet data prepare | check``: raw datasets -> prepared folders, and their validation.

Each dataset's module owns its format, its ``prepare_*`` (raw files -> prepared folder, through
:func:`meteornet.data.jobs.run_jobs`: resumable, atomic, with a summary) and its ``check_*``
(every problem of a prepared folder, with its file); this module only names them for the CLI.
"""

from __future__ import annotations

from .flyingthings3d import check_flyingthings3d, prepare_flyingthings3d
from .jobs import Summary, run_jobs
from .kitti_prepare import check_kitti_seg, prepare_kitti_seg
from .kitti_flow import check_kitti_meteornet, prepare_kitti_flow
from .msr_action import check_msr_action, prepare_msr_action
from .flow_checks import check_flyingthings3d_flownet3d, check_hplflownet, check_kitti_flownet3d
from .synthia_prepare import check_synthia, prepare_synthia

def _tables() -> tuple[dict, dict]:
    from .registry import DATASETS, PREPARE_ONLY, DatasetSpec

    preparers, checkers = {}, {}
    for name, spec in DATASETS.items():
        if spec.prepare:
            preparers[name] = spec.function(spec.prepare)
        if spec.check:
            checkers[name] = spec.function(spec.check)
    for name, (module, prepare, check) in PREPARE_ONLY.items():
        spec = DatasetSpec("", module, "")
        preparers[name] = spec.function(prepare)
        if check:
            checkers[name] = spec.function(check)
    return preparers, checkers


#: ``meteornet data prepare NAME`` / ``check NAME``: from the registry's table
PREPARERS, CHECKERS = _tables()

__all__ = ["CHECKERS", "PREPARERS", "Summary", "check_flyingthings3d", "check_flyingthings3d_flownet3d", "check_hplflownet",
           "check_kitti_flownet3d", "check_kitti_meteornet", "check_kitti_seg", "check_msr_action", "check_synthia",
           "prepare_flyingthings3d", "prepare_kitti_flow", "prepare_kitti_seg", "prepare_msr_action", "prepare_synthia",
           "run_jobs"]
