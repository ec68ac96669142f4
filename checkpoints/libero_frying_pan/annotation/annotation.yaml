objects:
- id: 1
  name: frying pan
- id: 2
  name: stove
- id: 3
  name: robot
width: 224
height: 224
source_bag: work/reproduce/libero_frying_pan/bags/libero_frying_pan-canonical-seed0
stamp_ns: 1050000000
backend: grabcut
mask_sha256: ab105a73ce806bae766fb8681ba4ff45111c413452e7f828add51e589601ee49
scribbles: simulated from /sim/masks
T_base_camera:
- -7.3e-08
- 0.62826645
- -0.777998244
- 1.318613175
- 1.0
- -7.3e-08
- -1.52e-07
- 0.0
- -1.52e-07
- -0.777998244
- -0.62826645
- 0.698350024
- 0.0
- 0.0
- 0.0
- 1.0
iou_vs_sim:
  frying pan: 0.9835
  stove: 0.9906
  robot: 0.9215
camera_k:
- 270.3919189857867
- 0.0
- 111.5
- 0.0
- 270.3919189857867
- 111.5
- 0.0
- 0.0
- 1.0
