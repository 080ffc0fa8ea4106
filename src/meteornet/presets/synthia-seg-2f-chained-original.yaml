# Synthia 4D, the released network and its training (xingyul/meteornet@5e7dd5f, semantic_seg_synthia/:
# train_chained_flow.py, command_train_chained_flow.sh, synthia_dataset_chained_flow.py; docs/training.md lists every value with its
# source line): MeteorNet-seg-m with fidelity original (biases before BatchNorm, epsilon 1e-3,
# time twice in layer 1, absolute time with the newest frame first, no dropout, FPS and
# grouping from index 0), 2 frames of 8192 points with rgb; the released command runs this variant (command_train_chained_flow.sh: num_frame=2).
# Adam lr 1.0e-3 x0.7 every 200k samples (never below 1e-5), BatchNorm momentum 0.5 halved every
# 200k samples, batch 8, 150 epochs; flip, scale 0.8-1.2, rotation about the vertical y axis;
# class weights 1/log(1.2 + frequency); trained on trainval (as trainval_raw.txt). Not the
# released half-scene crops with context (docs/training.md). data.root=<folder made by
# `meteornet data prepare synthia`>.
# Chained grouping: set data.params.flow_root=<folder of <SEQ>-<FFFFFF>.npz with backward_flow (16384, 3)>.
name: synthia-seg-2f-chained-original
task: seg
seed: 0
num_frames: 2                  # command_train_chained_flow.sh:10 (num_frame)
model:
  name: meteornet_seg_m         # models/model_part_seg_meteor_chained_flow.py (seg-m widths)
  in_channels: 3
  num_classes: 12
  grouping: chained
  fidelity: original
data:
  name: synthia
  root: null
  params: {num_points: 8192, flow_root: null}  # command_train_chained_flow.sh:9 (num_point=8192)
  augment: {rotate_z: 180, vertical_axis: 1, flip_x: true, scale: [0.8, 1.2], scale_per_axis: false}  # synthia_dataset_*.py augment()
train:
  epochs: 150                   # command_train_chained_flow.sh:11 (max_epoch=150)
  batch_size: 8                # command_train_chained_flow.sh:12
  lr: 1.0e-3                     # command_train_chained_flow.sh:13
  lr_decay: 0.7                 # train_chained_flow.py: --decay_rate 0.7, staircase
  decay_samples: 200000         # train_chained_flow.py: --decay_step 200000 (samples: batch * BATCH_SIZE)
  lr_min: 1.0e-5                # train_chained_flow.py: tf.maximum(learning_rate, 0.00001)
  bn_momentum: original         # train_chained_flow.py: BN_INIT_DECAY 0.5, BN_DECAY_DECAY_RATE 0.5, BN_DECAY_CLIP 0.99
  weight_decay: 0.0
  class_weights: auto           # synthia_dataset_*.py: 1 / log(1.2 + labelweights)
eval:
  split: test
  absent_classes: all           # train_chained_flow.py eval: a class never predicted nor present scores IoU 0 and counts
