# Supplementary Note 5.2: Poisson shot noise at K mean photons per measurement pixel.
# photons: null (noiseless), a number, or [lo, hi] (drawn per sample, log-uniform).
photons: 100
read_noise: 0.0     # Gaussian read noise, standard deviation in photons
background: 0.0     # mean background photons per pixel (its mean is removed again)
