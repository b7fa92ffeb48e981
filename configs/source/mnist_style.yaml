# Synthetic handwritten digits (no download), 28 x 28 shown on a monitor in the N x N frame.
name: mnist_style
width: [0.6, 1.25]          # pen sigma range, canvas pixels
slant: 0.35                 # max shear
rotation: 12.0              # max rotation, deg
jitter: 0.05                # control-point jitter (fraction of the glyph box)
display_scale: [0.75, 1.0]  # fraction of N the 28-pixel canvas spans
display_shift: 0.05         # max shift of the canvas, fraction of N
