# Scene flow on the embedded synthetic_flow scenes, small enough for a laptop CPU
# (8 epochs of 32 steps, 11 s each on 2 cores). MeteorNet-flow, direct grouping, 3 frames.
name: flow-synthetic-quick
task: flow
seed: 0
num_frames: 3
model:
  name: meteornet_flow
  in_channels: 0
  npoints: [256, 64, 16, 8]
data:
  name: synthetic_flow
  train_size: 256
  val_size: 32
  test_size: 64
  params: {num_frames: 4, num_points: 512}
  augment: {rotate_z: 180}
train:
  epochs: 8
  batch_size: 8
  lr: 1.0e-3
eval: {split: test}
