# Semantic segmentation on the ray-cast LiDAR streets (lidar_seg, docs/lidar_sim.md): SYNTHIA's 12
# classes, a Velodyne HDL-64E at 10 Hz with its rolling shutter (16 slices), the ego motion removed
# with the sensor poses; each frame 1,024 of the returns within 35 m, intensity as the feature.
# MeteorNet-seg-s, direct grouping, 3 frames, 8 epochs of 20 steps (about 2.5 min per run on 2 cores).
# The items take about 3 s each to ray-cast: give data.cache a folder to make them once
# (reproduce synthetic --data lidar does, in parallel).
name: lidar-seg-quick
task: seg
seed: 0
num_frames: 3
model:
  name: meteornet_seg_s
  in_channels: 1
  num_classes: 12
  npoints: [512, 128, 32, 16]
data:
  name: lidar_seg
  train_size: 160
  val_size: 24
  test_size: 48
  params: {num_frames: 3, num_points: 1024, sensor: hdl64, max_range: 35.0}
  augment: {rotate_z: 180, flip_x: true, scale: [0.95, 1.05]}
train:
  epochs: 8
  batch_size: 8
  lr: 2.0e-3
eval: {split: test}
