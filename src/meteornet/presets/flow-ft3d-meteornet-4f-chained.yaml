# MeteorNet-flow (chained-flow grouping on the ground-truth backward flow (into_past) of frames t and t-1), 4 frames, on the 4-frame FlyingThings3D
# samples made by `meteornet data prepare flyingthings3d` (20,000 train / 2,000 test, as the
# paper's Table 3), 2048 points per frame, random rotation about the vertical (camera y)
# axis. Then fine-tune on KITTI with flow-kitti-meteornet-4f-direct and
# train.init_from=<this run's best.pt>. data.root=<the prepared folder>.
name: flow-ft3d-meteornet-4f-chained
task: flow
seed: 0
num_frames: 4
model:
  name: meteornet_flow
  in_channels: 0
  grouping: chained
data:
  name: flyingthings3d_meteornet
  root: null
  params: {num_points: 2048}
  augment: {rotate_z: 180, vertical_axis: 1}
train:
  epochs: 150
  batch_size: 16
  lr: 1.0e-3
eval: {split: test}
