# Three-frame scene flow for real sweeps with the ego motion removed: MeteorNet-flow (direct
# grouping) on the recipe of lidar-flow-ego-2f. Every frame is moved into the reference frame's
# (T-2) coordinates (data.flow_ego: remove, meteornet.data.pipeline.ego: the motion to the next
# frame fitted to the items' ego_flow, the motion to the first to the backward flow of the
# reference frame's static points); in predict / eval / predict --stream ICP measures both motions
# on the scans (one ICP per new frame in a stream) and the network's flow is carried back through
# the motion to the next frame. The ray-cast streets as an Argoverse 2 car sees them (its two
# VLP-32C heads), the ground kept, xyz only, ego speeds 0-20 m/s, 512 of a pool of 1,024 returns
# within 35 m per frame (a fresh 512 every epoch), width 0.25, 640 training streets seen 20 times
# (1,600 steps); ego_shift up to 5 cm (what ICP may leave of the motion). Items of 3 frames.
# (Chained grouping follows backward flows that ICP-aligned frames no longer hold: refused with
# data.flow_ego: remove.)
name: lidar-flow-ego-3f
task: flow
seed: 0
num_frames: 3
model:
  name: meteornet_flow
  in_channels: 0
  npoints: [512, 256, 64, 16]
  sa_radius: [0.88, 1.9, 3.8, 10.0]
  width: 0.25
data:
  name: lidar_flow
  train_size: 640
  val_size: 48
  test_size: 48
  params: {num_frames: 3, num_points: 512, pool: 1024, sensor: av2, max_range: 35.0, ground: keep,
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
