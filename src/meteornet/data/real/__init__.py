"""The paper's real datasets, each with its format, loader, ``prepare_*`` (raw download -> prepared
folder, through :mod:`.jobs`: parallel, resumable, atomic) and ``check_*`` (every problem of a
prepared folder, with its file) side by side: :mod:`.msr_action`; :mod:`.synthia` and
:mod:`.synthia_prepare`; :mod:`.kitti` and :mod:`.kitti_prepare` (segmentation), :mod:`.kitti_flow`
(multi-frame scene flow from the raw drives); :mod:`.flyingthings3d`; the released scene-flow
formats (:mod:`.scene_flow_files`, :mod:`.hplflownet`, their checks in :mod:`.flow_checks`);
Argoverse 2 scene flow with the challenge's metrics (:mod:`.argoverse2_flow`); and the generated
datasets written in these formats (:mod:`.export`)."""
