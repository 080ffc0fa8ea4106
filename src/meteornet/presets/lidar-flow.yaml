# Scene flow on the ray-cast LiDAR streets, the longer run: the ground removed as in the quick
# preset, 2,048 returns per frame, 4x the training streets (1,280), twice the test streets, radii
# by the same rule on these sweeps (0.58 / 1.2 / 2.0 / 6.6 m with 1024 / 256 / 64 / 16 centres),
# 40 epochs, lr x0.7 every 12,800 samples (10 epochs). MeteorNet-flow, direct grouping, 3 frames; items of 4 frames.
name: lidar-flow
task: flow
seed: 0
num_frames: 3
model:
  name: meteornet_flow
  in_channels: 1
  npoints: [1024, 256, 64, 16]
  sa_radius: [0.58, 1.2, 2.0, 6.6]
  width: 0.25
data:
  name: lidar_flow
  train_size: 1280
  val_size: 48
  test_size: 96
  params: {num_frames: 4, num_points: 2048, sensor: hdl64, max_range: 35.0, ground: remove}
  augment: {rotate_z: 10, ego_shift: 0.3}  # the sensor faces the way the car drives; +-3 m/s of ego speed
train:
  epochs: 40
  batch_size: 8
  lr: 3.0e-3
  decay_samples: 12800
eval: {split: test}
