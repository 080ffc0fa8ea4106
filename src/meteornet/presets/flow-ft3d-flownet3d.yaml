# FlowNet3D on FlowNet3D's FlyingThings3D .npz files (2 frames, 2048 points), the FlowNet3D
# recipe: Adam lr 1e-3, batch 16, 150 epochs. data.root=<folder with TRAIN*.npz, TEST*.npz>.
name: flow-ft3d-flownet3d
task: flow
seed: 0
num_frames: 2
model:
  name: flownet3d
  in_channels: 0
data:
  name: flyingthings3d_flownet3d
  root: null
  params: {num_points: 2048}
  augment: {}
train:
  epochs: 150
  batch_size: 16
  lr: 1.0e-3
eval: {split: test}
