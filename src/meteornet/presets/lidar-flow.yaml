# Scene flow on the ray-cast LiDAR streets, the longer run: the ground removed and the augmentation
# as in the quick preset, 2,048 returns per frame, twice the training streets (2,560, seen 10 times:
# 3,200 steps, lr x0.7 every 6,400 samples), twice the test streets, radii by the same rule on these
# sweeps (0.58 / 1.2 / 2.0 / 6.6 m with 1024 / 256 / 64 / 16 centres). MeteorNet-flow, direct
# grouping, 3 frames; items of 4 frames.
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
  train_size: 2560
  val_size: 96
  test_size: 96
  params: {num_frames: 4, num_points: 2048, sensor: hdl64, max_range: 35.0, ground: remove}
  augment: {rotate_z: 10, ego_shift: 0.3}  # the sensor faces the way the car drives; +-3 m/s of ego speed
train:
  epochs: 10
  batch_size: 8
  lr: 3.0e-3
  decay_samples: 6400
eval: {split: test}
