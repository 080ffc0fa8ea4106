# KITTI segmentation (paper Sec. 5.2, Table 4): Car / Pedestrian+Cyclist / Background per
# point of the labelled frame, MeteorNet-seg (direct grouping) on the labelled frame and
# its 2 predecessor(s) from the raw drives (ego motion removed with the OXTS poses), the
# Frustum PointNet train / val split. Needs data.root=<folder made by
# `meteornet data prepare kitti_seg --frames 3`> (holding ImageSets/train.txt, val.txt).
name: kitti-seg-3f-direct
task: seg
seed: 0
num_frames: 3
model:
  name: meteornet_seg_m
  in_channels: 0
  num_classes: 3
data:
  name: kitti_seg
  root: null
  params: {num_points: 16384}
  augment: {rotate_z: 10, flip_x: false, scale: [0.95, 1.05]}
train:
  epochs: 100
  batch_size: 8
  lr: 1.6e-3
eval: {split: val}
