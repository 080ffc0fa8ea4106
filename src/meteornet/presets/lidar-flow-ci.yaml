# Scene flow on the ray-cast LiDAR streets, sized for a 2-core machine (`meteornet reproduce
# synthetic --data lidar --task flow --ci`, docs/lidar_sim.md): lidar-flow-quick's sensor, ground
# removal, range, augmentation, radii and 1,600 steps, with half its training streets (640,
# seen 20 times) and each frame read as 512 of a pool of 1,024 returns, a fresh 512 every epoch in
# training (data.resample: epoch, as the real datasets' loaders draw a fresh subset of a sweep).
# The items are lidar-flow-quick's first 640 training streets and all its validation and test
# streets, bit for bit (a pool of 1,024 is drawn as its 1,024 points are). SA1 on every input
# point (512 centres), the flow embedding on 256 as in lidar-flow-quick: with 128 the ego's motion
# was not learnt. About half lidar-flow-quick's time a step.
name: lidar-flow-ci
task: flow
seed: 0
num_frames: 3
model:
  name: meteornet_flow
  in_channels: 1
  npoints: [512, 256, 64, 16]
  sa_radius: [0.88, 1.9, 3.8, 10.0]
  width: 0.25
data:
  name: lidar_flow
  train_size: 640
  val_size: 48
  test_size: 48
  params: {num_frames: 4, num_points: 512, pool: 1024, sensor: hdl64, max_range: 35.0, ground: remove}
  augment: {rotate_z: 10, ego_shift: 0.3}  # the sensor faces the way the car drives; +-3 m/s of ego speed
train:
  epochs: 20
  batch_size: 8
  lr: 3.0e-3
  decay_samples: 3200
eval: {split: test}
