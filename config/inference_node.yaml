# Parameters of the inference node (python -m dadt_ros.nodes.inference_node), loaded with
#   --ros-args --params-file config/inference_node.yaml
# "/**" applies them whatever the node is named or remapped to. Topics are relative names (points
# in, detections and markers out, model_update in) resolved in the node's namespace: run it with
# __ns:=/robot1, or move one with -r points:=/lidar/front/points (docs/ros_api.md).
/**:
  ros__parameters:
    # Checkpoint to serve; "" = the shipped model (dadt_ros/models/pretrained).
    checkpoint: ""
    # Minimum detection score, 0..1; may change while running (as may the diagnostics limits).
    score_threshold: 0.3
    # Input cloud QoS: sensor_data (best effort, what drivers publish) or reliable (bag replay).
    qos: sensor_data
    # Clouds with more points are rejected before they are decoded.
    max_points: 2000000
    # Dense-layer precision: auto (bf16 only on a CPU with native bf16, else fp32), fp32, bf16.
    precision: auto
    # Dense-layer engine: auto (measure PyTorch and ONNX Runtime once per machine), torch, onnxruntime.
    backend: auto
    # Compute threads; 0: up to 4 of the cores this process may use (an adaptation worker beside
    # it runs at a lower priority, so inference keeps its cores when they are shared).
    threads: 0
    # Metres added to each cloud's z for the model (and taken off its boxes): this LiDAR's
    # height above the road minus the model's training sensor's (shipped model: Pandar40, 1.6 m).
    # `dadt eval --data ROOT --z-shift auto` estimates it from labelled frames.
    z_shift: 0.0
    # TF frame of the published detections and markers; "" = each cloud's own. Without a
    # transform yet they stay in the cloud's frame (counted as tf_unavailable in diagnostics).
    target_frame: ""
    # TF frame whose z = 0 is the road (base_footprint, or a base_link on the ground): set, the
    # z_shift comes from TF (the cloud frame's height in it minus the model's sensor's).
    ground_frame: ""
    # Intensity scaling to the model's 0..1: unit (as is), byte (0..255 counts), tanh.
    intensity_mode: unit
    # Diagnostics WARN when fewer clouds than this arrive per second, or when the p95
    # cloud-to-detections latency is over this budget; 0 = not checked. Both may change while
    # running. WARN too after 1 s without a cloud while active.
    expected_rate_hz: 0.0
    latency_budget_ms: 0.0
    # Managed (lifecycle) node: true configures and activates at start; false waits
    # unconfigured for a lifecycle manager (ros2 lifecycle set /dadt_inference configure).
    autostart: true
