# DANN for inference inside the acquisition loop: the same matched A^T, then a U-net whose
# two stages run at 1/4 resolution on pixel-unshuffled channels (16 channels of 32 x 32 for a
# 128 x 128 image), so a frame costs about 1/14 of model=dann in onnxruntime; see README for
# the measured speed and PSNR against FISTA-TV.
defaults:
  - dann
  - _self_

unet:
  depth: 2
  downscale: 4
