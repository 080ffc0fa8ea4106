# Action recognition on synthetic_action, the longer run (20 epochs; not yet timed end to end).
name: action-synthetic
task: cls
seed: 0
num_frames: 4
model:
  name: meteornet_cls
  num_classes: 14
  npoints: [512, 256, 64]
data:
  name: synthetic_action
  train_size: 560
  val_size: 56
  test_size: 280
  clip_stride: 2
  params: {num_frames: 12, num_points: 512}
  augment: {scale: [0.9, 1.1]}
train:
  epochs: 20
  batch_size: 16
  lr: 1.0e-3
  decay_samples: 40000
eval: {split: test}
