# MSRAction3D (20 actions), PST-Transformer (Fan et al., TPAMI 2022) on clips of 12 frames with the
# released training (hehefan/PST-Transformer train-msr-small.py): 2048 points per frame, radius
# 0.3, 32 neighbours, spatial stride 32, temporal kernel 3 / stride 2 / padding (1, 0), dim 80,
# depth 5, 2 heads of 40, MLP 160; SGD (momentum 0.9, weight decay 1e-4) at lr 0.01 with a linear
# warm-up over 10 epochs and x0.1 at epochs 20 and 30, batch 14, 50 epochs, per-axis scaling
# 0.9-1.1. Needs data.root=<folder made by `meteornet data prepare msr_action`>.
name: msr-action-12f-psttransformer
task: cls
seed: 0
num_frames: 12
model:
  name: psttransformer_cls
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
