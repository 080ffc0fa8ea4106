# NTU RGB+D 60 (60 actions), cross-subject split, P4Transformer with the released NTU training
# (hehefan/P4Transformer models/ntu.py, train-ntu60.py): clips of 24 frames 2 apart (a clip at
# every 2nd frame), 2048 points per frame, radius 0.1 (the released depth unit: 100 / 65535 per
# millimetre), 32 neighbours, spatial stride 32, depth 10, 8 heads of 256, dropout 0.05 and 0.5
# in the head; SGD (momentum 0.9, weight decay 1e-4) at lr 0.01, warm-up over 10 epochs, x0.1 at
# epochs 10 and 15, batch 24, 20 epochs, per-axis scaling 0.9-1.1. Needs data.root=<folder made
# by `meteornet data prepare ntu`>.
name: ntu60-xsub-p4transformer
task: cls
seed: 0
num_frames: 24
model:
  name: p4transformer_cls
  num_classes: 60
  radius: 0.1
  depth: 10
  dim_head: 256
  dropout: 0.05
  head_dropout: 0.5
data:
  name: ntu
  root: null
  params: {version: 60, protocol: cross-subject, step: 2, num_points: 2048}
  augment: {scale: [0.9, 1.1]}
train:
  epochs: 20
  batch_size: 24
  optimizer: sgd
  momentum: 0.9
  lr: 0.01
  weight_decay: 1.0e-4
  lr_schedule: warmup_multistep
  warmup_epochs: 10
  lr_milestones: [10, 15]
  lr_decay: 0.1
eval: {split: test}
