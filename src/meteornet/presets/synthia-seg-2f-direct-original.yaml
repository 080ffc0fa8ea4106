# Synthia 4D, the released network and its training (xingyul/meteornet@5e7dd5f, semantic_seg_synthia/:
# train_direct.py, command_train_direct.sh, synthia_dataset_direct.py; docs/training.md lists every value with its
# source line): MeteorNet-seg-m with fidelity original (biases before BatchNorm, epsilon 1e-3,
# time twice in layer 1, absolute time with the newest frame first, no dropout, FPS and
# grouping from index 0), 2 frames of 8192 points with rgb; no released command runs 2 frames with direct grouping: the values of command_train_direct.sh, the released direct run, with num_frame=2 as the paper's Table 3.
# Adam lr 1.6e-3 x0.7 every 200k samples (never below 1e-5), BatchNorm momentum 0.5 halved every
# 200k samples, batch 12, 150 epochs; flip, scale 0.8-1.2, rotation about the vertical y axis;
# class weights 1/log(1.2 + frequency); trained on trainval (as trainval_raw.txt). Not the
# released half-scene crops with context (docs/training.md). data.root=<folder made by
# `meteornet data prepare synthia`>.
name: synthia-seg-2f-direct-original
task: seg
seed: 0
num_frames: 2                  # command_train_direct.sh:9 (num_frame) is 3 there
model:
  name: meteornet_seg_m         # models/model_part_seg_meteor_direct.py (seg-m widths)
  in_channels: 3
  num_classes: 12
  grouping: direct
  fidelity: original
data:
  name: synthia
  root: null
  params: {num_points: 8192}  # command_train_direct.sh:8 (num_point=8192)
  augment: {rotate_z: 180, vertical_axis: 1, flip_x: true, scale: [0.8, 1.2], scale_per_axis: false}  # synthia_dataset_*.py augment()
train:
  epochs: 150                   # command_train_direct.sh:10 (max_epoch=150)
  batch_size: 12                # command_train_direct.sh:11
  lr: 1.6e-3                     # command_train_direct.sh:12
  lr_decay: 0.7                 # train_direct.py: --decay_rate 0.7, staircase
  decay_samples: 200000         # train_direct.py: --decay_step 200000 (samples: batch * BATCH_SIZE)
  lr_min: 1.0e-5                # train_direct.py: tf.maximum(learning_rate, 0.00001)
  bn_momentum: original         # train_direct.py: BN_INIT_DECAY 0.5, BN_DECAY_DECAY_RATE 0.5, BN_DECAY_CLIP 0.99
  weight_decay: 0.0
  class_weights: auto           # synthia_dataset_*.py: 1 / log(1.2 + labelweights)
eval:
  split: test
  absent_classes: all           # train_direct.py eval: a class never predicted nor present scores IoU 0 and counts
