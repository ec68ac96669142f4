# groot_calibrate: eye_to_hand, horaud, 20 of 20 poses, residual 1.47 mm / 0.500 deg, PnP 0.16 px
parent_frame: panda_link0
child_frame: camera_color_optical_frame
translation: [1.061898, 0.002371, 0.435589]
rotation: [-0.65109754, -0.65387218, 0.27333077, 0.27168632]
