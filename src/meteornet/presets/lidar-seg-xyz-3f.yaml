# Semantic segmentation for real sweeps, xyz only: MeteorNet-seg-s (direct grouping, 3 frames) on the
# ray-cast LiDAR streets as a Velodyne HDL-64E records them (SemanticKITTI's sensor), SYNTHIA's 12
# classes, the ego motion removed with the sensor poses (real sequences: their poses), ego speeds
# 0-20 m/s, 2,048 of the returns within 35 m per frame, the intensity dropped (it does not mean the
# same on every sensor), lidar-seg's training budget (640 streets, 16 epochs of 80 steps).
# The items take about 3 s each to ray-cast: give data.cache a folder to make them once.
name: lidar-seg-xyz-3f
task: seg
seed: 0
num_frames: 3
model:
  name: meteornet_seg_s
  in_channels: 0
  num_classes: 12
  npoints: [1024, 256, 64, 32]
data:
  name: lidar_seg
  train_size: 640
  val_size: 48
  test_size: 96
  params: {num_frames: 3, num_points: 2048, sensor: hdl64, max_range: 35.0, ego_speed: [0.0, 20.0]}
  augment: {rotate_z: 180, flip_x: true, scale: [0.95, 1.05]}
  features: drop
train:
  epochs: 16
  batch_size: 8
  lr: 2.0e-3
  decay_samples: 2560
eval: {split: test}
