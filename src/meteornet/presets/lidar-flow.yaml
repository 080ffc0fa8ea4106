# Scene flow on the ray-cast LiDAR streets, the longer run: 2,048 returns per frame, 4x the
# training streets (1,280), twice the test streets, radii by the same rule on these sweeps
# (0.99 / 1.9 / 2.7 / 6.5 m with 1024 / 256 / 64 / 16 centres), 20 epochs, lr x0.7 every 3,200
# samples. MeteorNet-flow, direct grouping, 3 frames; items of 4 frames.
name: lidar-flow
task: flow
seed: 0
num_frames: 3
model:
  name: meteornet_flow
  in_channels: 1
  npoints: [1024, 256, 64, 16]
  sa_radius: [0.99, 1.9, 2.7, 6.5]
  width: 0.25
data:
  name: lidar_flow
  train_size: 1280
  val_size: 48
  test_size: 96
  params: {num_frames: 4, num_points: 2048, sensor: hdl64, max_range: 35.0}
  augment: {rotate_z: 180}
train:
  epochs: 20
  batch_size: 8
  lr: 3.0e-3
  decay_samples: 3200
eval: {split: test}
