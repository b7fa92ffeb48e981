# Learned primal-dual (Adler & Oektem 2018): K stages, each with the matched A / A^T of the
# camera, a dual CNN along the bins and a primal CNN on pixel-unshuffled channels
# (lift_dl/models/lpd.py). Exports to ONNX with dense ops only (TiledForward, TiledAdjoint).
name: lpd
lpd:
  stages: 5             # primal-dual iterations K
  width: 32             # hidden channels of every CNN
  primal_channels: 1    # image-space state (channel 0 is the image)
  dual_channels: 4      # sinogram-space state (channel 0 is back-projected)
  fold: 4               # primal CNNs run at 1/fold resolution on fold**2 channels per image
  dual_kernel: 5        # dual kernels span this many bins
