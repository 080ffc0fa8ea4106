# Two-frame scene flow for real sweeps with the ego motion removed (data.flow_ego: remove,
# meteornet.data.pipeline.ego): the network sees the second frame in the first frame's
# coordinates and learns the objects' own motion; in predict / eval ICP measures the ego motion on
# the two scans and the network's flow is carried back through it. Otherwise lidar-flow-av2-2f:
# the ray-cast streets as an Argoverse 2 car sees them (its two VLP-32C heads), the ground kept,
# xyz only, ego speeds 0-20 m/s, 512 of a pool of 1,024 returns within 35 m per frame (a fresh
# 512 every epoch), FlowNet3D at width 0.25, 640 training streets seen 20 times (1,600 steps);
# ego_shift only up to 5 cm (what ICP may leave of the motion).
name: lidar-flow-ego-2f
task: flow
seed: 0
num_frames: 2
model:
  name: flownet3d
  in_channels: 0
  npoints: [512, 256, 64, 16]
  sa_radius: [0.88, 1.9, 3.8, 10.0]
  width: 0.25
data:
  name: lidar_flow
  train_size: 640
  val_size: 48
  test_size: 48
  params: {num_frames: 2, num_points: 512, pool: 1024, sensor: av2, max_range: 35.0, ground: keep,
           ego_speed: [0.0, 20.0]}
  augment: {rotate_z: 10, ego_shift: 0.05}  # ego_shift: up to 5 cm of ICP's error left in the frames
  features: drop  # the intensity: xyz only
  flow_ego: remove
train:
  epochs: 20
  batch_size: 8
  lr: 3.0e-3
  decay_samples: 3200
eval: {split: test}
