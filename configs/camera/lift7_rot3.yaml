# Three rotations of the paper's camera (Supplementary Note 2.3): 21 views.
preset: lift7_limited
image_size: 128
resampling: true
rotations: 3
