# Semantic segmentation on the embedded synthetic_seg street scenes (parked vs moving cars,
# standing vs walking persons), small enough for a laptop CPU (8 epochs, 8 s each on 2 cores):
# MeteorNet-seg-s, direct grouping, 3 frames, 1024 points per frame, 8 classes.
name: seg-synthetic-quick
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
  train_size: 160
  val_size: 24
  test_size: 48
  params: {num_frames: 3, num_points: 1024}
  augment: {rotate_z: 180, flip_x: true, scale: [0.95, 1.05]}
train:
  epochs: 8
  batch_size: 8
  lr: 2.0e-3
eval: {split: test}
