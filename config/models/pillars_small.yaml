# PointPillars-style pillar encoder + 2-scale BEV encoder + CenterPoint head, front crop.
#
# Speed, benchmarks/inference.py on KITTI object 000000 (115k points), Xeon with AMX, 2 cores
# shared with other jobs (numbers move 2x with their load):
#   2 threads, light load: 56-61 ms p50 end-to-end; 1 thread under heavy load: 96-190 ms p50.
# No faster than second_small at the same 0.4 m head grid: its BEV encoder starts at 0.2 m cells.
# Training (benchmarks/training.py, batch 4, 1 thread, heavy load): ~180 ms per frame.
# On that AMX Xeon, bf16 autocast on the dense 2D part (the sparse 3D part stays fp32) was 2.2-2.5x
# faster end-to-end than fp32; on an AVX2-only CPU PyTorch emulates bf16 and it is ~8x SLOWER
# (docs/performance.md). Hence `precision: auto`: bf16 only where the CPU has it natively.
# channels-last vs NCHW: no difference beyond noise (the BEV canvas is built channels-last anyway).
# shared_regression halves the head (front 47 -> 21 ms, 360 167 -> 79 ms, 1 thread).
# On an oversubscribed CPU use 1 torch thread: 2 OpenMP threads then run 5-30x slower.
model:
  class_names: [Car, Pedestrian, Cyclist]
  # Front crop: x 0..51.2 m, |y| <= 25.6 m holds KITTI's camera field of view out to ~30 m
  # (beyond that the crop is narrower than the 81 deg view); z -3..1 m around a 1.73 m-high sensor.
  point_range: [0.0, -25.6, -3.0, 51.2, 25.6, 1.0]
  voxel_size: [0.2, 0.2, 4.0]  # one pillar per 0.2 m cell over the whole z range
  encoder_3d:
    name: pillars
    channels: 64
  bev_encoder:
    name: multiscale
    layer_nums: [3, 3]
    layer_strides: [2, 2]
    num_filters: [64, 128]
    upsample_strides: [1, 2]
    upsample_filters: [64, 64]
  head:
    name: center
    shared_channels: 64
    head_channels: 64
    shared_regression: true  # one box branch instead of four: head ~2x cheaper (measured)
    min_radius: 2
    min_overlap: 0.1
    top_k: 100
    score_threshold: 0.1
    nms: rotated
    nms_iou: [0.1, 0.1, 0.1]
  runtime:
    precision: auto  # bf16 only where the CPU has native bf16 (dadt_ros.compute.precision)
    channels_last: true
train:
  batch_size: 4
  epochs: 40
  lr: 0.003
  weight_decay: 0.01
  grad_clip: 10.0
  # KITTI labels only inside camera P2's view: 2 * atan(1242 / 2 / 721.5) = 81.4 deg horizontal
  # (image width and focal length from KITTI's calib P2). Train on that wedge of points.
  fov_deg: 82
  augment:
    flip_y: true
    rotation: 0.3927  # pi/8: the wedge stays mostly inside the crop
    scale: [0.95, 1.05]
    gt_sampling: {Car: 8, Pedestrian: 4, Cyclist: 4}
