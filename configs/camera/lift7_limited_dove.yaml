# The paper's camera with a Dove prism (Supplementary Note 2.3): 14 views.
preset: lift7_limited
image_size: 128
resampling: true
transform: dove
