# Noise of the depth-sense camera's helical-fibre capture, estimated as for capture_dof:
# about 2,700 photons at the maximum, 62-113 mean photons per measured bin in the lit
# rows, dark rows about 20 photons std.
photons: [50, 130]
read_noise: 20.0
background: 0.0
view_gain: 0.25     # lenslet throughputs: the views' light differs by up to 25 % in the captures
