# scikit-image's cameraman photograph (a cluttered evaluation image, Supplementary Fig. 7).
name: cameraman
