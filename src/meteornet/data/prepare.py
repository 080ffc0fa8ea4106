"""``meteornet data prepare | check``: raw datasets -> prepared folders, and their validation.

Each dataset's module owns its format, its ``prepare_*`` (raw files -> prepared folder, through
:func:`meteornet.data.jobs.run_jobs`: resumable, atomic, with a summary) and its ``check_*``
(every problem of a prepared folder, with its file); this module only names them for the CLI.
"""

from __future__ import annotations

from .flyingthings3d import check_flyingthings3d, prepare_flyingthings3d
from .jobs import Summary, run_jobs
from .kitti import check_kitti_seg, prepare_kitti_seg
from .kitti_flow import check_kitti_meteornet, prepare_kitti_flow
from .msr_action import check_msr_action, prepare_msr_action
from .scene_flow_files import check_flyingthings3d_flownet3d, check_hplflownet, check_kitti_flownet3d
from .synthia import check_synthia, prepare_synthia

PREPARERS = {"msr_action": prepare_msr_action, "kitti_seg": prepare_kitti_seg, "flyingthings3d": prepare_flyingthings3d,
             "synthia": prepare_synthia, "kitti_flow": prepare_kitti_flow}
CHECKERS = {"msr_action": check_msr_action, "kitti_seg": check_kitti_seg, "flyingthings3d": check_flyingthings3d,
            "kitti_meteornet": check_kitti_meteornet, "synthia": check_synthia,
            "flyingthings3d_flownet3d": check_flyingthings3d_flownet3d, "kitti_flownet3d": check_kitti_flownet3d,
            "hplflownet": check_hplflownet}

__all__ = ["CHECKERS", "PREPARERS", "Summary", "check_flyingthings3d", "check_flyingthings3d_flownet3d", "check_hplflownet",
           "check_kitti_flownet3d", "check_kitti_meteornet", "check_kitti_seg", "check_msr_action", "check_synthia",
           "prepare_flyingthings3d", "prepare_kitti_flow", "prepare_kitti_seg", "prepare_msr_action", "prepare_synthia",
           "run_jobs"]
