# Parameters of the adaptation node (python -m dadt_ros.nodes.adaptation_node), loaded with
#   --ros-args --params-file config/adaptation_node.yaml
# "/**" applies them whatever the node is named or remapped to. Floats must be written as floats
# (ROS parameters are typed: 1000000 is an integer and is refused for max_grad_norm).
# Topics are relative names resolved in the node's namespace: points and labels in (labels are
# vision_msgs/Detection3DArray with the stamp of the cloud they label), model_update out.
/**:
  ros__parameters:
    # Cloud QoS: sensor_data (best effort, what drivers publish) or reliable (bag replay).
    qos: sensor_data
    # Clouds and labels pair when their stamps differ by at most this.
    stamp_tolerance_ms: 1.0
    # Unpaired ones are dropped (and counted) once newer stamps are this much later.
    match_timeout_s: 2.0
    # Frame the labels must be in ("" = any). Labels in another frame than their cloud's are
    # moved into the cloud's with TF (/tf_static, /tf); without a transform they are rejected.
    frame_id: ""
    # TF frame whose z = 0 is the road (base_footprint): set, a run whose target_mount_height is
    # 0 takes the clouds' frame's height in it from TF (else it is estimated from the clouds).
    ground_frame: ""
    # Managed (lifecycle) node: true configures and activates at start; false waits unconfigured.
    autostart: true
    # Intensity scaling to the model's 0..1, as the inference node's: unit, byte, tanh.
    intensity_mode: unit
    max_points: 2000000
    # Persisted frame buffer (survives restarts, kill -9 included); "" = <cache>/adaptation/buffer.
    buffer_dir: ""
    buffer_capacity: 500
    # A run starts after this many new labelled frames; 0 = only on the ~/adapt service.
    train_every_n: 50
    min_frames: 5
    # Initial (base) model; "" = the shipped checkpoint. Accepted runs become the next base.
    checkpoint: ""
    # Finetuning options: dadt_ros/dadt/options.py documents each one, its range and default
    # (test/dadt/test_options.py checks these values against it).
    # vanilla finetuning (the default while it measures better on real frames) or dadt
    # (teacher distillation, PLBG to source_beams).
    method: vanilla
    # keep: start from the pre-trained head (classes it knows); new: a fresh head (the paper).
    head: keep
    source_beams: 40
    plbg: true
    # match: the teacher keeps the target beams nearest the source sensor's elevations;
    # even: source_beams evenly spaced (the paper); auto: match for a known sensor profile.
    plbg_select: auto
    # align: DADT's teacher also sees the cloud from the source sensor's mounting height (the
    # road as far below it as below the source); off: as the paper; auto: align where the source
    # sensor has a profile and the clouds show a road. target_mount_height is this LiDAR's
    # height above the road in m (0 = estimated from the buffered clouds).
    teacher_height: auto
    target_mount_height: 0.0
    steps: 200
    # Wall-time budget of a run in s (0.0 = none); patience: validations without a better score
    # before a run stops (0 = off).
    time_budget_s: 0.0
    patience: 0
    batch_size: 4
    # Peak learning rate; 0.0 = by head: 0.0002 keep (a kept head forgets less), 0.002 new.
    lr: 0.0
    validations: 2
    # Checkpoint kept: best, last, or auto (last when fewer than 5 frames validate).
    checkpoint_rule: auto
    # Held-out share of the buffer: the same frames judge every run and are never trained on.
    val_fraction: 0.2
    # kitti: moderate 3D AP R40; waymo: LEVEL_1 AP; mean over classes with ground truth.
    metric: kitti
    # Publish unless the new model's validation AP is lower than the current one's by more.
    tolerance_ap: 1.0
    # A logged (pre-clipping) gradient norm above this stops a run as diverged; 0.0 = off.
    # A randomly initialised head starts near 1e2..1e4 (second_small under DADT: ~1.2e4).
    max_grad_norm: 1000000.0
    # The trainer's threads (0: the cores the inference node leaves, at least 1) and niceness
    # (lower priority, so inference keeps its rate on shared cores).
    worker_threads: 0
    worker_nice: 10
    # Precision of the trainer's dense layers: auto (bf16 only on a CPU with native bf16), fp32, bf16.
    precision: auto
    # Device of the trainer (student and teacher): auto (the first CUDA GPU where torch sees one
    # and spconv is a CUDA build, else the CPU), cpu, cuda or cuda:N.
    device: auto
    seed: 0
