# FlowNet3D on FlowNet3D's FlyingThings3D .npz files (2 frames, 2048 points, RGB as the input
# features), the FlowNet3D recipe: Adam lr 1e-3 x0.7 every 200k samples, BatchNorm momentum
# 0.5 halved every 200k samples, batch 16, 150 epochs. data.root=<folder with TRAIN*.npz, TEST*.npz>.
name: flow-ft3d-flownet3d
task: flow
seed: 0
num_frames: 2
model:
  name: flownet3d
  in_channels: 3
data:
  name: flyingthings3d_flownet3d
  root: null
  params: {num_points: 2048, color: true}
  augment: {}
train:
  epochs: 150
  batch_size: 16
  lr: 1.0e-3
  bn_momentum: original
eval: {split: test}
