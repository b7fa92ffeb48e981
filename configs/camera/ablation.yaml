# The camera an ablation sweeps: n_views lenslets in an arrangement
# (limited [-45, 45], full [0, 180), dove = limited + Dove prism, rot3 = limited x 3 rotations).
preset: uniform
image_size: 128
n_views: 7
arrangement: limited
resampling: true
