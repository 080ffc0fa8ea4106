# Scene flow on the embedded synthetic_flow scenes, sized for a laptop CPU (2 cores: 12 epochs of
# 2.5-4.5 min, docs/results.md): 3-5 compound objects (1.5-3.5 m, 3-6 parts each) moving over a
# bumpy ground, seen by a moving sensor (every point moves), 512 points per frame over 6 x 6 m. The radii follow the rule of
# meteornet.data.pipeline.flow_stats (SA radius = median distance to the half-full ball's farthest
# point, on these scenes: 0.61 / 0.91 / 1.3 / 2.7 m); up-convolutions take the 8 nearest.
# The networks run at width 0.25 (every MLP a quarter of the paper's width) for CPU speed;
# FlowNet3D and MeteorNet-flow get the same width. MeteorNet-flow, direct grouping, 3 frames.
name: flow-synthetic-quick
task: flow
seed: 0
num_frames: 3
model:
  name: meteornet_flow
  in_channels: 0
  npoints: [256, 64, 16, 8]
  sa_radius: [0.61, 0.91, 1.3, 2.7]
  width: 0.25
data:
  name: synthetic_flow
  train_size: 4000
  val_size: 256
  test_size: 128
  params: {num_frames: 4, num_points: 512, extent: 6.0, num_objects: [3, 5], size_range: [1.5, 3.5], parts: [3, 6], ground_share: 0.1,
           terrain: 0.3, ego_speed: 1.5, ego_yaw: 0.05, max_speed: 1.0, max_yaw: 0.1}
  augment: {rotate_z: 180}
train:
  epochs: 12
  batch_size: 8
  lr: 3.0e-3
  decay_samples: 12000
eval: {split: test}
