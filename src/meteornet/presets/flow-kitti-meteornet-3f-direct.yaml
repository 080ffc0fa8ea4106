# MeteorNet-flow (direct grouping, 3 frames) fine-tuned on MeteorNet's multi-frame KITTI
# scene flow (first 100 samples train, last 50 test), as the paper's Table 4. Start from a
# model pretrained on FlyingThings3D: train.init_from=<checkpoint>. data.root=<folder of
# <id>.npz with points1..points4, flow, mask> as gen_kitti_flow.py writes them. The files
# are read in reversed time (f0+3, f0+2, f0+1, f0 as t-3 .. t; the target is the flow of f0's
# points towards f0+1), so the model's reference frame is the last one.
name: flow-kitti-meteornet-3f-direct
task: flow
seed: 0
num_frames: 3
model:
  name: meteornet_flow
  in_channels: 0
  grouping: direct
  reference: last
data:
  name: kitti_meteornet
  root: null
  params: {num_points: 16384}
  augment: {}
train:
  epochs: 100
  batch_size: 4
  lr: 1.0e-4
eval: {split: test}
