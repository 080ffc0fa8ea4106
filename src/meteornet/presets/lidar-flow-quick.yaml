# Scene flow on the ray-cast LiDAR streets (lidar_flow, docs/lidar_sim.md): a Velodyne HDL-64E at
# 10 Hz with its rolling shutter, each frame in its own sensor coordinates (the ego motion kept, as
# KITTI's scene flow), the ground removed as the KITTI scene-flow protocol and Argoverse 2's
# evaluation remove it (returns under 0.3 m above the road dropped), 1,024 of the other returns
# within 35 m per frame, intensity as the feature; the flow of frame T-2's points one revolution
# on. 1024 / 256 / 64 / 16 centres: with 512 / 128 / 32 / 16 the flow embedding's level (128
# centres in 35 m) was too coarse to measure the ego's 0.5-1.5 m per revolution, and FlowNet3D and
# direct grouping stayed at the mean flow on static points (docs/lidar_sim.md); the radii are the
# rule of meteornet.data.pipeline.flow_stats for those coarser centres (median distance to the half-full
# ball's farthest point: 0.88 / 1.9 / 3.8 / 10 m), kept as measured. Width 0.25 for CPU speed, the
# same for FlowNet3D. 1,280 training streets seen 10 times
# (1,600 steps, lr x0.7 every 400): 320 streets seen 40 times are learnt by heart (training loss
# falling, validation EPE not). A yaw jitter of +-10 degrees only (the sensor faces the way the car
# drives, as the KITTI presets) and the ego driving up to 0.3 m further or shorter per frame
# (augment.ego_shift), so that no street's speed can be learnt by heart either. MeteorNet-flow,
# direct grouping, 3 frames; items of 4 frames (about 3 s each to ray-cast: give data.cache a
# folder, as reproduce synthetic --data lidar does, which makes them in parallel).
name: lidar-flow-quick
task: flow
seed: 0
num_frames: 3
model:
  name: meteornet_flow
  in_channels: 1
  npoints: [1024, 256, 64, 16]
  sa_radius: [0.88, 1.9, 3.8, 10.0]
  width: 0.25
data:
  name: lidar_flow
  train_size: 1280
  val_size: 48
  test_size: 48
  params: {num_frames: 4, num_points: 1024, sensor: hdl64, max_range: 35.0, ground: remove}
  augment: {rotate_z: 10, ego_shift: 0.3}  # the sensor faces the way the car drives; +-3 m/s of ego speed
train:
  epochs: 10
  batch_size: 8
  lr: 3.0e-3
  decay_samples: 3200
eval: {split: test}
