"""The light-field half of LIFT (Supplementary Note 3): lenslet arrangement analysis,
refocus by shear, focal stacks, focus measures, depth from focus, all-in-focus fusion,
depth calibration and the synthetic light-field scenes."""
