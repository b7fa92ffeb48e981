# A broad procedural training distribution for models that must generalise
# (lift_dl/data/general.py): piecewise-constant shapes, smooth random fields and their flat
# regions, Gabor textures and gratings, sparse points, curves, digits and garments, then a random
# look per frame (inversion, whole-frame or disc support, background level, contrast).
# Holds none of `lift report generalisation`'s test images. Weights are shares of the samples.
name: general
weights: {shapes: 0.25, fields: 0.15, textures: 0.15, points: 0.07, curves: 0.08, digits: 0.15, garments: 0.15}
contrast: [0.35, 1.0]     # peak value of a frame, log-uniform
background: [0.0, 0.4]    # background level under the support, fraction of the peak
background_p: 0.4         # probability of a background
full_frame: 0.4           # probability that the whole frame is lit (else a disc of radius 0.3-0.75 N)
invert: 0.1               # probability of a dark scene on a bright background
