# Poisson noise of NLOS wall frames: mean photons per measurement pixel, log-uniform per frame.
# `lift nlos simulate --photons P` (P = the largest expected count of the whole measurement)
# gives lit frames about 0.0035 P to 0.1 P mean counts (letter_T and point at 0.5 m, 64 x 64,
# 14 views), so [0.2, 300] spans P = 50 to 3000.
photons: [0.2, 300]
read_noise: 0.0
background: 0.0
