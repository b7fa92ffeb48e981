# scikit-image's Shepp-Logan phantom (evaluation image, Supplementary Fig. 7).
name: shepp_logan
