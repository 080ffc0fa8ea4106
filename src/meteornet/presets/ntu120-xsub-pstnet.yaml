# NTU RGB+D 120 (120 actions), cross-subject split, PSTNet with the released NTU training
# (hehefan/Point-Spatio-Temporal-Convolution models/sequence_classification.py NTU, train-ntu.py):
# clips of 23 frames 2 apart (a clip at every 2nd frame), 2048 points per frame, radius 0.1 (the
# released depth unit: 100 / 65535 per millimetre), 9 neighbours; SGD (momentum 0.9, weight decay
# 1e-4) at lr 0.01, warm-up over 10 epochs, x0.1 at epochs 5 and 10, batch 16, 20 epochs,
# per-axis scaling 0.9-1.1. Needs data.root=<folder made by `meteornet data prepare ntu`>.
name: ntu120-xsub-pstnet
task: cls
seed: 0
num_frames: 23
model:
  name: pstnet_cls
  num_classes: 120
  variant: ntu
  radius: 0.1
data:
  name: ntu
  root: null
  params: {version: 120, protocol: cross-subject, step: 2, num_points: 2048}
  augment: {scale: [0.9, 1.1]}
train:
  epochs: 20
  batch_size: 16
  optimizer: sgd
  momentum: 0.9
  lr: 0.01
  weight_decay: 1.0e-4
  lr_schedule: warmup_multistep
  warmup_epochs: 10
  lr_milestones: [5, 10]
  lr_decay: 0.1
eval: {split: test}
