# n_views uniform over angle_range (deg); a 180-deg range is half-open.
preset: uniform
image_size: 128
n_views: 7
angle_range: [-45.0, 45.0]
resampling: null   # on where a turned lenslet can record every view, else an ideal detector
