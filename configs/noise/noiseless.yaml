photons: null
read_noise: 0.0
background: 0.0
