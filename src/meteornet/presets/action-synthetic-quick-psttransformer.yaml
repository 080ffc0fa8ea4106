# Action recognition on the embedded synthetic_action figures (as action-synthetic-quick: 14
# actions, clips of 4 frames of 12-frame sequences, 256 points per frame), PST-Transformer at the
# released MSR size (dim 80, depth 5, 2 heads of 40, MLP 160) with 32 anchors per anchor frame
# (spatial stride 8), radius 0.7 (as the P4Transformer preset), 32 neighbours, temporal kernel 3 /
# stride 2 / padding (1, 0).
name: action-synthetic-quick-psttransformer
task: cls
seed: 0
num_frames: 4
model:
  name: psttransformer_cls
  num_classes: 14
  spatial_stride: 8
  radius: 0.7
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
