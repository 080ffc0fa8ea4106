# Action recognition on the embedded synthetic_action figures (as action-synthetic-quick: 14
# actions, clips of 4 frames of 12-frame sequences, 256 points per frame), PSTNet's MSRAction
# network at a quarter of its widths (width 0.25), radius 0.5, 9 neighbours.
name: action-synthetic-quick-pstnet
task: cls
seed: 0
num_frames: 4
model:
  name: pstnet_cls
  num_classes: 14
  width: 0.25
data:
  name: synthetic_action
  train_size: 168
  val_size: 28
  test_size: 140
  clip_stride: 4
  params: {num_frames: 12, num_points: 256}
  augment: {scale: [0.9, 1.1]}
train:
  epochs: 10
  batch_size: 16
  lr: 1.0e-3
eval: {split: test}
