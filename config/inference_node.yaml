# Parameters of the inference node (python -m dadt_ros.nodes.inference_node), loaded with
#   --ros-args --params-file config/inference_node.yaml
# "/**" applies them whatever the node is named or remapped to.
/**:
  ros__parameters:
    # Checkpoint to serve; "" = the shipped model (dadt_ros/models/pretrained).
    checkpoint: ""
    # Minimum detection score, 0..1; the only parameter that may change while running.
    score_threshold: 0.3
    input_topic: /points
    detections_topic: /dadt/detections
    markers_topic: /dadt/markers
    update_topic: /dadt/model_update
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
    # frame_id of the outputs; "" keeps each cloud's own.
    frame_id_override: ""
    # Intensity scaling to the model's 0..1: unit (as is), byte (0..255 counts), tanh.
    intensity_mode: unit
