# Semantic segmentation on the ray-cast LiDAR streets, the longer run: the quick preset's sensor
# and classes with 2,048 returns per frame, 4x the training streets (640), twice the test streets,
# MeteorNet-seg-s with 1024 / 256 / 64 / 32 centres, 16 epochs (80 steps each), lr x0.7 every
# 4 epochs. MeteorNet-seg-s, direct grouping, 3 frames.
name: lidar-seg
task: seg
seed: 0
num_frames: 3
model:
  name: meteornet_seg_s
  in_channels: 1
  num_classes: 12
  npoints: [1024, 256, 64, 32]
data:
  name: lidar_seg
  train_size: 640
  val_size: 48
  test_size: 96
  params: {num_frames: 3, num_points: 2048, sensor: hdl64, max_range: 35.0}
  augment: {rotate_z: 180, flip_x: true, scale: [0.95, 1.05]}
train:
  epochs: 16
  batch_size: 8
  lr: 2.0e-3
  decay_samples: 2560
eval: {split: test}
