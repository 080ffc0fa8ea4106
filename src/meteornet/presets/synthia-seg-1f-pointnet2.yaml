# Synthia 4D semantic segmentation (paper Table 3): PointNet++ (one frame), the baseline.
# 12 classes (Void ignored), 8192 points per frame with rgb, the paper's split (sequences
# 1, 2, 4 without sunset / spring / fog, plus 05-FOG, train, as the original trainval_raw.txt:
# no validation, best.pt = the last epoch; 06-SUNSET / 06-SPRING test; data.params.train_split=train
# holds 05-FOG out for validation),
# the original's schedule (lr 1.6e-3, batch 12) and augmentation (flip, scale 0.8-1.2,
# rotation about the vertical y axis). data.root=<folder made by `meteornet data prepare synthia`>.
name: synthia-seg-1f-pointnet2
task: seg
seed: 0
num_frames: 1
model:
  name: pointnet2_seg
  in_channels: 3
  num_classes: 12
data:
  name: synthia
  root: null
  params: {num_points: 8192}
  augment: {rotate_z: 180, vertical_axis: 1, flip_x: true, scale: [0.8, 1.2], scale_per_axis: false}
train:
  epochs: 150
  batch_size: 12
  lr: 1.6e-3
eval: {split: test}
