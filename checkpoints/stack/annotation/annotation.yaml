objects:
- id: 1
  name: red cube
- id: 2
  name: green cube
- id: 3
  name: robot
width: 224
height: 224
source_bag: work/reproduce/stack/bags/stack-canonical-seed0
stamp_ns: 1050000000
backend: grabcut
mask_sha256: 9717d054e5dcca38eeb6a6246adb95a80c2305831362a5cdba0da767ce22a69b
scribbles: simulated from /sim/masks
T_base_camera:
- 0.0
- 0.706147844
- -0.708064419
- 1.06
- 1.0
- 0.0
- 0.0
- 0.0
- 0.0
- -0.708064419
- -0.706147844
- 0.438
- 0.0
- 0.0
- 0.0
- 1.0
iou_vs_sim:
  red cube: 0.9778
  green cube: 0.9746
  robot: 0.995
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
