# Instantaneous relay-wall images of random hidden scenes (lift_dl/data/nlos_wall.py), rendered
# by the NLOS renderer at one time bin each: points, patches and letters at random depths,
# positions, sizes and tilts; three-bounce paths with the Gaussian system jitter.
name: nlos_wall
wall_size: 1.0              # side of the wall field, m (lift nlos simulate --wall-size)
depth: [0.2, 0.9]           # object distance from the wall, m
size: [0.1, 0.5]            # side of a patch or letter, m
offset: 0.25                # largest |x|, |y| of an object centre, m
tilt: 30.0                  # largest tilt from facing the wall, deg
max_objects: 2
weights: {points: 0.25, patch: 0.35, letter: 0.4}
samples: 12                 # lattice samples per side of a patch or letter (jittered in their cells)
dt: [6.0, 12.0]             # time bin, ps (log-uniform per frame)
jitter: 60.0                # system jitter FWHM, ps
laser: [0.0, 0.0]           # laser spot on the wall, m
