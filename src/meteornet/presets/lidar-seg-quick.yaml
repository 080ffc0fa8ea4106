# Semantic segmentation on the ray-cast LiDAR streets (lidar_seg, docs/lidar_sim.md): SYNTHIA's 12
# classes, a Velodyne HDL-64E at 10 Hz with its rolling shutter (16 slices), the ego motion removed
# with the sensor poses; each frame 2,048 of the returns within 35 m, intensity as the feature.
# MeteorNet-seg-s, direct grouping, 3 frames. The items take about 3 s each to ray-cast: give
# data.cache a folder to make them once (reproduce synthetic --data lidar does, in parallel).
name: lidar-seg-quick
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
  train_size: 200
  val_size: 24
  test_size: 48
  params: {num_frames: 3, num_points: 2048, sensor: hdl64, max_range: 35.0}
  augment: {rotate_z: 180, flip_x: true, scale: [0.95, 1.05]}
train:
  epochs: 10
  batch_size: 8
  lr: 2.0e-3
eval: {split: test}
