# Action recognition on the embedded synthetic_action figures (14 actions, 4 of them pairs
# of the same poses in opposite order), small enough for a laptop CPU (about 2 minutes on
# 2 cores): MeteorNet-cls on clips of 4 frames of 12-frame sequences, 256 points per frame.
# Training uses every 4th clip; evaluation every clip, summed per sequence.
name: action-synthetic-quick
task: cls
seed: 0
num_frames: 4
model:
  name: meteornet_cls
  num_classes: 14
  npoints: [256, 128, 32]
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
  lr: 2.0e-3
eval: {split: test}
