# Synthia 4D semantic segmentation (paper Table 3): MeteorNet-seg-m, 2 frames, chained-flow
# grouping: set data.params.flow_root=<folder of <SEQ>-<FFFFFF>.npz with backward_flow
# (16384, 3)>, the flow of each prepared point to the previous frame (the paper estimates it
# with a FlowNet3D trained on FlyingThings3D).
# 12 classes (Void ignored), 8192 points per frame with rgb, the paper's split (sequences
# 1, 2, 4 without sunset / spring / fog, plus 05-FOG, train, as the original trainval_raw.txt:
# no validation, best.pt = the last epoch; 06-SUNSET / 06-SPRING test; data.params.train_split=train
# holds 05-FOG out for validation),
# the original's schedule (lr 1.6e-3, batch 12) and augmentation (flip, scale 0.8-1.2,
# rotation about the vertical y axis). data.root=<folder made by `meteornet data prepare synthia`>.
name: synthia-seg-2f-chained
task: seg
seed: 0
num_frames: 2
model:
  name: meteornet_seg_m
  in_channels: 3
  num_classes: 12
  grouping: chained
data:
  name: synthia
  root: null
  params: {num_points: 8192, flow_root: null}
  augment: {rotate_z: 180, vertical_axis: 1, flip_x: true, scale: [0.8, 1.2], scale_per_axis: false}
train:
  epochs: 150
  batch_size: 12
  lr: 1.6e-3
eval: {split: test}
