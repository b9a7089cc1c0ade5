#!/usr/bin/env bash
# The main job on the embedded defaults: beams and pseudo low-beam generation on a real KITTI
# frame, detections of the shipped pre-trained model on real KITTI frames, and the online loop
# (replay -> inference node -> adaptation node -> hot-swap) on the bundled bag.
set -euo pipefail
cd "$(dirname "$0")/.."
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-42}
export FASTRTPS_DEFAULT_PROFILES_FILE=${FASTRTPS_DEFAULT_PROFILES_FILE:-$PWD/config/fastdds_shm.xml}
dadt=.venv/bin/dadt
py=.venv/bin/python
out=.cache/demo
mkdir -p "$out"
step() { printf '\n== %s\n' "$*"; }

kitti_root=$($py -c 'from dadt_ros.data.shared_data import kitti_0005_root
try:
    print(kitti_0005_root())
except FileNotFoundError:
    pass')
if [ -n "$kitti_root" ]; then
  frame="$kitti_root/training/velodyne/000110.bin"
  data="$kitti_root"
  fov=--fov-only
  frames=100:132
  echo "real data: KITTI drive 0005 at $kitti_root"
else
  echo "no ../shared/data: using a simulated HDL-64E scene instead"
  data=$out/sim_hdl64
  $dadt simulate --sensor hdl64 --frames 12 --seed 7 --out "$data" > /dev/null
  frame="$data/training/velodyne/000000.bin"
  fov=
  frames=0:12
fi

step "beams of one scan (K-means on the inclination angle, paper eq. 1)"
$dadt beams "$frame"
step "pseudo low-beam generation: the beams nearest the Pandar40 source's, as DADT's teacher sees the cloud"
$dadt plbg "$frame" --match pandar40 --out "$out/plbg_pandar40.bin"

step "detections of the shipped pre-trained model (simulated Pandar40 source) on frames $frames"
$dadt eval --data "$data" --frames "$frames" $fov
$dadt detect --data "$data" --frames "$frames" $fov --out "$out/predictions" > /dev/null
$py - "$data" "$out" "$frames" "${fov:+1}" <<'PY'
import sys
from pathlib import Path

from dadt_ros.data.kitti import KittiDataset
from dadt_ros.data.loading import parse_frame_range
from dadt_ros.eval.runner import predict_frames
from dadt_ros.models.serving import load_for_serving
from dadt_ros.render import render_bev

data, out, frames, fov = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], bool(sys.argv[4])
ds = KittiDataset(data, fov_only=fov)
frame = ds[list(range(len(ds)))[parse_frame_range(frames)][-1]]
model, _, _ = load_for_serving()
det = predict_frames(model, [frame], score_threshold=0.3, fov_only=fov, progress=False)[0]
path = out / f"detections_{frame.frame_id}.png"
render_bev(frame.points, path=path, gt_boxes=frame.boxes, gt_names=frame.names, det=det,
           title=f"frame {frame.frame_id}: labels (green) and detections (score >= 0.3)")
print(f"{len(det)} detections on frame {frame.frame_id}; picture: {path}")
PY

step "online loop: replay -> inference node -> adaptation node (DADT) -> validated hot-swap"
# The nodes get one stretch of frames; the test bag is a later stretch they never receive (2
# frames apart, as in real_folds), so its "after" AP is scored on frames the tuner never saw.
if [ -n "$kitti_root" ]; then
  bag=$out/kitti_0005_88-120_fov.mcap
  test_bag=$out/kitti_0005_122-132_fov.mcap
  [ -f "$bag" ] || $dadt bag from-kitti "$kitti_root" --frames 88:120 --fov-only --out "$bag" > /dev/null
  [ -f "$test_bag" ] || $dadt bag from-kitti "$kitti_root" --frames 122:132 --fov-only --out "$test_bag" > /dev/null
else
  bag=  # the bundled simulated bag
  test_bag=$out/sim_hdl64_fov82_seed8.mcap
  [ -f "$test_bag" ] || $dadt bag from-sim --sensor hdl64 --frames 10 --seed 8 --fov 82 --out "$test_bag" > /dev/null
fi
$dadt bringup ${bag:+--bag "$bag"} --test-bag "$test_bag" --params config/demo.yaml --render "$out/render"
