# Scene flow on synthetic_flow, the longer run (20 epochs x 128 steps; not yet timed end to end):
# MeteorNet-flow, direct grouping, 3 frames, 1024 points per frame.
name: flow-synthetic
task: flow
seed: 0
num_frames: 3
model:
  name: meteornet_flow
  in_channels: 0
  npoints: [512, 128, 32, 8]
data:
  name: synthetic_flow
  train_size: 1024
  val_size: 64
  test_size: 128
  params: {num_frames: 4, num_points: 1024}
  augment: {rotate_z: 180}
train:
  epochs: 20
  batch_size: 8
  lr: 1.0e-3
  decay_samples: 40000
eval: {split: test}
