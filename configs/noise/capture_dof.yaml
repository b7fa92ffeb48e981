# Noise of the DOF camera's captures, estimated from the captures themselves
# (lift_dl.io.capture.estimate_noise: variance of neighbouring time rows against level;
# README "The DANN on the real camera"): about 2,200 photons at the capture's maximum,
# 27-126 mean photons per measured bin in the lit rows (10th-90th percentile), dark rows
# 0.3-1.4 photons std; the straight fibre's dark rows keep about 6 photons per bin of
# background (the helix's 0). Drawn per frame over a wider range: dim frames (a pulse
# entering or leaving, the capture's tails) are most of a capture's rows.
photons: [5, 150]
read_noise: 1.5
background: 0.0
view_gain: 0.25     # lenslet throughputs: the views' light differs by up to 25 % in the captures
offset: 8.0         # background photons per bin left in the data, uniform in [0, 8] per frame
view_shift: 0.75    # sub-pixel calibration error of each view's centre, bins
sensor_blur: 0.7    # blur along the sensor beyond the model, Gaussian sigma up to 0.7 bins
