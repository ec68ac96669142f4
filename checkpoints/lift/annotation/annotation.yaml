objects:
- id: 1
  name: cube
- id: 2
  name: robot
width: 224
height: 224
source_bag: work/reproduce/lift/bags/lift-canonical-seed0
stamp_ns: 1050000000
backend: grabcut
mask_sha256: ba015f72ba6ba669a5a9304f86750c7b2f872087303e2704e7701443b3e8358b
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
  cube: 0.9731
  robot: 0.9937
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
