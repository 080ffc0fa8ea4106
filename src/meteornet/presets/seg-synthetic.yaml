# Semantic segmentation on synthetic_seg, the longer run: the quick preset's scenes and
# model with 4x the training scenes, twice the test scenes and 16 epochs (80 steps each),
# lr x0.7 every 4 epochs. MeteorNet-seg-s, direct grouping, 3 frames, 1024 points per frame.
name: seg-synthetic
task: seg
seed: 0
num_frames: 3
model:
  name: meteornet_seg_s
  in_channels: 0
  num_classes: 8
  npoints: [512, 128, 32, 16]
data:
  name: synthetic_seg
  train_size: 640
  val_size: 48
  test_size: 96
  params: {num_frames: 3, num_points: 1024}
  augment: {rotate_z: 180, flip_x: true, scale: [0.95, 1.05]}
train:
  epochs: 16
  batch_size: 8
  lr: 2.0e-3
  decay_samples: 2560
eval: {split: test}
