# The NLOS camera (Supplementary Note 6.2): a 7-lenslet LIFT camera turned n_views / 7 times,
# so n_views projections sample [0, 180) uniformly (lift_dl.nlos.wall.nlos_geometry); the same
# geometry `lift nlos simulate --grid N --views n_views` writes, so the fingerprints match.
preset: nlos
image_size: 64
n_views: 14
