objects:
- id: 1
  name: yellow and white mug
- id: 2
  name: right plate
- id: 3
  name: robot
width: 224
height: 224
source_bag: work/reproduce/libero_mug_on_plate/bags/libero_mug_on_plate-canonical-seed0
stamp_ns: 1050000000
backend: grabcut
mask_sha256: 449c617402dc4c7c0fbc4a2590ab2926e198853f6810d9e118e821e84e53fb7d
scribbles: simulated from /sim/masks
T_base_camera:
- -1.723e-06
- 0.528769744
- -0.848765314
- 1.116577372
- 1.0
- 7.82e-07
- -1.543e-06
- 0.0
- -1.52e-07
- -0.848765314
- -0.528769744
- 0.54
- 0.0
- 0.0
- 0.0
- 1.0
iou_vs_sim:
  yellow and white mug: 0.9616
  right plate: 0.9865
  robot: 0.9575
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
