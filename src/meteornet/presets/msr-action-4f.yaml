# MSRAction3D (20 actions), MeteorNet-cls on clips of 4 frames, as the paper (Table 2):
# 2048 points per frame, subjects 1-5 train / 6-10 test, every clip at stride 1, sequence
# accuracy from the summed clip softmax. Needs data.root=<folder made by
# `meteornet data prepare msr_action`>.
name: msr-action-4f
task: cls
seed: 0
num_frames: 4
model:
  name: meteornet_cls
  num_classes: 20
data:
  name: msr_action
  root: null
  params: {num_points: 2048}
  augment: {scale: [0.9, 1.1]}
train:
  epochs: 100
  batch_size: 16
  lr: 1.0e-3
eval: {split: test}
