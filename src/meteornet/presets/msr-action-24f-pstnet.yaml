# MSRAction3D (20 actions), PSTNet (Fan et al., ICLR 2021) on clips of 24 frames with the released
# training (hehefan/Point-Spatio-Temporal-Convolution train-msr.py): the MSRAction network
# (multiplication, sum pooling), radius 0.5, 9 neighbours, 2048 points per frame; SGD (momentum
# 0.9, weight decay 1e-4) at lr 0.01 with a linear warm-up over 10 epochs and x0.1 at epochs 20
# and 30, batch 16, 35 epochs, per-axis scaling 0.9-1.1. Subjects 1-5 train / 6-10 test, every
# clip, sequence accuracy from the summed clip outputs. Needs data.root=<folder made by
# `meteornet data prepare msr_action`>.
name: msr-action-24f-pstnet
task: cls
seed: 0
num_frames: 24
model:
  name: pstnet_cls
  num_classes: 20
data:
  name: msr_action
  root: null
  params: {num_points: 2048}
  augment: {scale: [0.9, 1.1]}
train:
  epochs: 35
  batch_size: 16
  optimizer: sgd
  momentum: 0.9
  lr: 0.01
  weight_decay: 1.0e-4
  lr_schedule: warmup_multistep
  warmup_epochs: 10
  lr_milestones: [20, 30]
  lr_decay: 0.1
eval: {split: test}
