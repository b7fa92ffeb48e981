# DANN for inference inside the acquisition loop: the same matched A^T, then a U-net whose
# stages run at 1/4 resolution on pixel-unshuffled channels (16 channels of 32 x 32 for a
# 128 x 128 image). About 5x fewer operations than model=dann; see README for the measured
# speed and PSNR against FISTA-TV.
defaults:
  - dann
  - _self_

unet:
  downscale: 4
