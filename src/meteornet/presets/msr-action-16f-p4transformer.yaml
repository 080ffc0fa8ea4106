# MSRAction3D (20 actions), P4Transformer (Fan et al., CVPR 2021) on clips of 16 frames with the
# released training (hehefan/P4Transformer train-msr.py): 2048 points per frame, radius 0.7,
# 32 neighbours, spatial stride 32, temporal kernel 3 / stride 2 / padding (1, 0), dim 1024,
# depth 5, 8 heads of 128, MLP 2048; SGD (momentum 0.9, weight decay 1e-4) at lr 0.01 with a
# linear warm-up over 10 epochs and x0.1 at epochs 20 and 30, batch 14, 50 epochs, per-axis
# scaling 0.9-1.1. Subjects 1-5 train / 6-10 test, every clip, sequence accuracy from the
# summed clip outputs. Needs data.root=<folder made by `meteornet data prepare msr_action`>.
name: msr-action-16f-p4transformer
task: cls
seed: 0
num_frames: 16
model:
  name: p4transformer_cls
  num_classes: 20
data:
  name: msr_action
  root: null
  params: {num_points: 2048}
  augment: {scale: [0.9, 1.1]}
train:
  epochs: 50
  batch_size: 14
  optimizer: sgd
  momentum: 0.9
  lr: 0.01
  weight_decay: 1.0e-4
  lr_schedule: warmup_multistep
  warmup_epochs: 10
  lr_milestones: [20, 30]
  lr_decay: 0.1
eval: {split: test}
