# seg-synthetic-quick with the causal MeteorNet-seg-s (model.causal: every layer samples each frame
# on its own and groups past frames only: layer 1 reaches 2 frames back, layers 2-4 stay in their
# frame), the network whose stream computes each frame once (docs/streaming.md). Same data, epochs
# and seed as seg-synthetic-quick; npoints // 3 = 512 / 128 / 32 / 16 centres per frame, as many
# per frame as seg-synthetic-quick has over its 3 frames. Test mIoU 60.5 % over seeds 0-2 against
# seg-synthetic-quick's 55.1 % (docs/streaming.md).
name: seg-synthetic-causal-quick
task: seg
seed: 0
num_frames: 3
model:
  name: meteornet_seg_s
  in_channels: 0
  num_classes: 8
  npoints: [1536, 384, 96, 48]
  causal: true
data:
  name: synthetic_seg
  train_size: 160
  val_size: 24
  test_size: 48
  params: {num_frames: 3, num_points: 1024}
  augment: {rotate_z: 180, flip_x: true, scale: [0.95, 1.05]}
train:
  epochs: 8
  batch_size: 8
  lr: 2.0e-3
eval: {split: test}
