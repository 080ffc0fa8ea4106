# Action recognition on synthetic_action, the longer run: the quick preset's figures, model and
# test split with twice the training sequences and 15 epochs (3x the quick budget), lr x0.7
# every 5 epochs. MeteorNet-cls, clips of 4 frames of 12-frame sequences, 256 points per frame.
name: action-synthetic
task: cls
seed: 0
num_frames: 4
model:
  name: meteornet_cls
  num_classes: 14
  npoints: [256, 128, 32]
data:
  name: synthetic_action
  train_size: 336
  val_size: 28
  test_size: 140
  clip_stride: 4
  params: {num_frames: 12, num_points: 256}
  augment: {scale: [0.9, 1.1]}
train:
  epochs: 15
  batch_size: 16
  lr: 2.0e-3
  decay_samples: 5040
eval: {split: test}
