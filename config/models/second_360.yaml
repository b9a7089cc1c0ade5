# SECOND-style sparse 3D encoder + 2-scale BEV encoder + CenterPoint head, full 360 deg.
#
# Speed, KITTI object 000000 (all 115k points): 4x the BEV cells of second_small, so ~4x its dense
# cost: 1 thread 243-586 ms p50 depending on load, 2 threads light load ~160 ms. Over the 100 ms
# budget on 2 CPU cores: use the front crop there, or coarser voxels.
# On that AMX Xeon, bf16 autocast on the dense 2D part (the sparse 3D part stays fp32) was 2.2-2.5x
# faster end-to-end than fp32; on an AVX2-only CPU PyTorch emulates bf16 and it is ~8x SLOWER
# (docs/performance.md). Hence `precision: auto`: bf16 only where the CPU has it natively.
# channels-last vs NCHW: no difference beyond noise (the BEV canvas is built channels-last anyway).
# shared_regression halves the head (front 47 -> 21 ms, 360 167 -> 79 ms, 1 thread).
# On an oversubscribed CPU use 1 torch thread: 2 OpenMP threads then run 5-30x slower.
model:
  class_names: [Car, Pedestrian, Cyclist]
  # Full 360 deg, 51.2 m each way (e.g. nuScenes / Waymo / a ROS sensor with no camera crop).
  point_range: [-51.2, -51.2, -3.0, 51.2, 51.2, 1.0]
  voxel_size: [0.2, 0.2, 0.2]
  encoder_3d:
    name: second
    channels: [16, 32, 64]
    strides: [1, 2, 2]
    blocks: [1, 1, 1]
    out_channels: 64
    out_z_stride: 2
  bev_encoder:
    name: multiscale
    layer_nums: [3, 3]
    layer_strides: [1, 2]
    num_filters: [64, 128]
    upsample_strides: [2, 4]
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
  augment:
    flip_y: true
    rotation: 0.7854  # pi/4
    scale: [0.95, 1.05]
    gt_sampling: {Car: 8, Pedestrian: 4, Cyclist: 4}
