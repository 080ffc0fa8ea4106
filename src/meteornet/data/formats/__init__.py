"""Point files as users bring them: :mod:`.point_files` (``.npy`` / ``.npz`` / ``.txt`` / ``.ply`` /
``.pcd`` / ``.las``, one frame or a sequence per file; ``.ply`` output) and :mod:`.bin_layouts`
(the columns of raw float32 ``.bin`` files: KITTI, nuScenes / Lyft, xyz; known, never guessed)."""
