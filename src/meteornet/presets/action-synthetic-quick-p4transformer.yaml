# Action recognition on the embedded synthetic_action figures (as action-synthetic-quick: 14
# actions, clips of 4 frames of 12-frame sequences, 256 points per frame), P4Transformer at a
# laptop's size: 32 anchors per anchor frame (spatial stride 8), radius 0.7, 32 neighbours, the
# released temporal kernel 3 / stride 2 / padding (1, 0), dim 128, depth 2, 4 heads of 32, MLP 256.
name: action-synthetic-quick-p4transformer
task: cls
seed: 0
num_frames: 4
model:
  name: p4transformer_cls
  num_classes: 14
  spatial_stride: 8
  dim: 128
  depth: 2
  heads: 4
  dim_head: 32
  mlp_dim: 256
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
