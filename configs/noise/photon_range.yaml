# Photon level drawn per sample, log-uniform in [lo, hi]: robustness to exposure.
photons: [10, 1000]
read_noise: 0.0
background: 0.0
