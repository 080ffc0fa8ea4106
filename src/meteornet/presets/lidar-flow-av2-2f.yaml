# Two-frame scene flow for real sweeps, trained on the ray-cast LiDAR streets (lidar_flow,
# docs/lidar_sim.md) as an Argoverse 2 car sees them: its two VLP-32C heads (the 64 elevations of
# the `av2` sensor), each frame in its own sensor coordinates, the ground kept (a user's sweep
# runs as recorded; Argoverse 2's evaluation scores the points above it), xyz only (intensity
# means something else on every unit), and an ego
# speed drawn from 0 to 20 m/s per street (the generated streets' default, 5-15 m/s, never stands
# still, and the recorded Argoverse 2 log drives at 0.65 m/s). 512 of a pool of 1,024 returns
# within 35 m per frame (a fresh 512 every epoch), FlowNet3D at width 0.25 with the radii and
# centres of lidar-flow-ci, 640 training streets seen 20 times (1,600 steps). Items of 2 frames.
name: lidar-flow-av2-2f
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
  augment: {rotate_z: 10, ego_shift: 0.3}
  features: drop  # the intensity: xyz only
train:
  epochs: 20
  batch_size: 8
  lr: 3.0e-3
  decay_samples: 3200
eval: {split: test}
