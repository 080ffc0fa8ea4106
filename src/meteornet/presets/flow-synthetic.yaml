# Scene flow on synthetic_flow, the longer run: the quick preset's scenes and networks with
# twice the training scenes and 8 epochs (8,000 steps, 1.6x the quick budget), lr x0.7 every
# 2 epochs. MeteorNet-flow, direct grouping, 3 frames.
name: flow-synthetic
task: flow
seed: 0
num_frames: 3
model:
  name: meteornet_flow
  in_channels: 0
  npoints: [256, 64, 16, 8]
  sa_radius: [0.61, 0.91, 1.3, 2.7]
  width: 0.25
data:
  name: synthetic_flow
  train_size: 8000
  val_size: 256
  test_size: 128
  params: {num_frames: 4, num_points: 512, extent: 6.0, num_objects: [3, 5], size_range: [1.5, 3.5], parts: [3, 6], ground_share: 0.1,
           terrain: 0.3, ego_speed: 1.5, ego_yaw: 0.05, max_speed: 1.0, max_yaw: 0.1}
  augment: {rotate_z: 180}
train:
  epochs: 8
  batch_size: 8
  lr: 3.0e-3
  decay_samples: 16000
eval: {split: test}
