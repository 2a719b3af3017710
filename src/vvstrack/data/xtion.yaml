# Asus Xtion PRO LIVE RGB camera of the reference paper (640x480, driver default intrinsics),
# in the ROS camera_calibration format.
image_width: 640
image_height: 480
camera_name: xtion_rgb
camera_matrix:
  rows: 3
  cols: 3
  data: [570.3422, 0.0, 319.5, 0.0, 570.3422, 239.5, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.0, 0.0, 0.0, 0.0, 0.0]
