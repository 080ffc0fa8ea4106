# Semantic segmentation on synthetic_seg, the longer run (20 epochs x 80 steps; not yet timed end to end).
name: seg-synthetic
task: seg
seed: 0
num_frames: 3
model:
  name: meteornet_seg_s
  in_channels: 0
  num_classes: 8
  npoints: [1024, 256, 64, 16]
data:
  name: synthetic_seg
  train_size: 640
  val_size: 48
  test_size: 96
  params: {num_frames: 3, num_points: 2048}
  augment: {rotate_z: 180, flip_x: true, scale: [0.95, 1.05]}
train:
  epochs: 20
  batch_size: 8
  lr: 2.0e-3
  decay_samples: 40000
eval: {split: test}
