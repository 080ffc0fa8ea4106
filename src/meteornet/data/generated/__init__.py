"""Datasets generated from a seed, embedded in the package (no download): :mod:`.toy` (the paper's
particles, Sec. 4), :mod:`.synthetic_action`, :mod:`.synthetic_seg`, :mod:`.synthetic_flow` (on
:mod:`.base`, the splits and per-item seeds they share, and :mod:`.geometry`, their shapes), and
the ray-cast LiDAR (:mod:`.lidar_sim`) with its datasets (:mod:`.lidar_seq`: ``lidar_seg``,
``lidar_flow``) and its drives written as KITTI-style files (:mod:`.lidar_files`)."""
