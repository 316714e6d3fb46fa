%YAML:1.0
calib_time: synthetic
K_Thermal: 400 0 320 0 401 256 0 0 1
K_RGB: 600 0 640 0 601 512 0 0 1
R: 1 0 0 0 1 0 0 0 1
T: 0.1 -0.02 0.003
