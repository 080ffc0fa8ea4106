# MSRAction3D, the released network and its training (xingyul/meteornet@5e7dd5f, action_cls/: train.py,
# command_train.sh, msr_dataset.py, model_cls_direct.py; docs/training.md lists every value
# with its source line): MeteorNet-cls with fidelity original (biases before BatchNorm,
# epsilon 1e-3, time twice in layer 1, absolute time, the flatten head, FPS and grouping from
# index 0), 16 frames of 2048 points (command_train.sh: num_frame=8; the paper's Table 2 runs 4 to
# 24), Adam lr 1e-3 x0.7 every 200k samples (never below 1e-5), BatchNorm momentum 0.5 halved
# every 200k samples, batch 16, 150 epochs, per-axis scaling 0.9-1.1. Needs data.root=<folder
# made by `meteornet data prepare msr_action`>.
name: msr-action-16f-original
task: cls
seed: 0
num_frames: 16
model:
  name: meteornet_cls
  num_classes: 20
  fidelity: original
data:
  name: msr_action
  root: null
  params: {num_points: 2048}        # command_train.sh:8 (num_point=2048)
  augment: {scale: [0.9, 1.1], scale_per_axis: true}  # msr_dataset.py:65 (uniform(0.9, 1.1, size=3))
train:
  epochs: 150                   # command_train.sh:10 (max_epoch=150)
  batch_size: 16                # command_train.sh:11
  lr: 1.0e-3                    # command_train.sh:12
  lr_decay: 0.7                 # train.py:37 (--decay_rate), staircase (:91)
  decay_samples: 200000         # train.py:36 (--decay_step: samples, batch * BATCH_SIZE)
  lr_min: 1.0e-5                # train.py:92 (tf.maximum(learning_rate, 0.00001))
  bn_momentum: original         # train.py:68-71 (BN_INIT_DECAY 0.5 halved every decay_step, decay <= 0.99)
  weight_decay: 0.0             # no weight decay in tf_util's layers (weight_decay=None)
eval: {split: test}
