# FlowNet3D on FlowNet3D's FlyingThings3D .npz files, exactly as the released training
# (xingyul/flownet3d@HEAD: train.py, command_train.sh; docs/training.md lists every value with its
# source line): 2 frames of 2048 points with RGB, Adam lr 1e-3 x0.7 every 200k samples (never
# below 1e-5), BatchNorm momentum 0.5 halved every 200k samples, batch 16, 151 epochs (range(151)).
# data.root=<folder with TRAIN*.npz, TEST*.npz>.
name: flow-ft3d-flownet3d-original
task: flow
seed: 0
num_frames: 2
model:
  name: flownet3d
  in_channels: 3
data:
  name: flyingthings3d_flownet3d
  root: null
  params: {num_points: 2048, color: true}  # command_train.sh: --num_point 2048; train.py: colour channels
  augment: {}                   # train.py: no augmentation, a shuffle of the point order only
train:
  epochs: 151                   # command_train.sh: --max_epoch 151
  batch_size: 16                # command_train.sh: --batch_size 16
  lr: 1.0e-3                    # command_train.sh: --learning_rate 0.001
  lr_decay: 0.7                 # train.py:31 (--decay_rate 0.7), staircase
  decay_samples: 200000         # train.py:30 (--decay_step 200000)
  lr_min: 1.0e-5                # train.py:79 (tf.maximum(learning_rate, 0.00001))
  bn_momentum: original         # train.py:59-62 (BN_INIT_DECAY 0.5, BN_DECAY_DECAY_RATE 0.5, BN_DECAY_CLIP 0.99)
  weight_decay: 0.0
eval: {split: test}
