# Scene flow on synthetic_flow, the longer run: the quick preset's scenes (512 points per frame)
# and model with 3x the training scenes and 10 epochs (960 steps, 3.75x the quick budget),
# lr x0.7 every 2 epochs. MeteorNet-flow, direct grouping, 3 frames.
name: flow-synthetic
task: flow
seed: 0
num_frames: 3
model:
  name: meteornet_flow
  in_channels: 0
  npoints: [256, 64, 16, 8]
data:
  name: synthetic_flow
  train_size: 768
  val_size: 32
  test_size: 64
  params: {num_frames: 4, num_points: 512}
  augment: {rotate_z: 180}
train:
  epochs: 10
  batch_size: 8
  lr: 1.0e-3
  decay_samples: 1536
eval: {split: test}
