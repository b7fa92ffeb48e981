# Noise of the DOF camera's captures, estimated from the captures themselves
# (lift_dl.io.capture.estimate_noise: variance of neighbouring time rows against level;
# README "The DANN on the real camera"): about 2,200 photons at the capture's maximum,
# 27-95 mean photons per measured bin in the lit rows (10th-90th percentile), dark rows
# 0.3-1.4 photons std. Drawn per frame over a slightly wider range.
photons: [20, 120]
read_noise: 1.5
background: 0.0
view_gain: 0.25     # lenslet throughputs: the views' light differs by up to 25 % in the captures
