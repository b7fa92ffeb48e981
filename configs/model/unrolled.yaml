# Unrolled proximal gradient (lift_dl/models/unrolled.py): the DANN fast model's A^T and U-net
# give x0, then K stages x <- x + CNN_k([x, c A^T (A x - y)]) on 4 x 4 pixel-unshuffled
# channels (32 x 32 for a 128 x 128 image: the U-net's own layout, which A takes and A^T gives
# directly) with the camera's exact A / A^T and small bias-free CNNs. Trains from random weights
# with trainer.initialiser_fraction (the DANN part first, experiment=lpd_fast), or from a
# model=dann_fast checkpoint (trainer.init_from=FAST/checkpoints/best.ckpt); exports to ONNX
# with dense ops only.
name: unrolled
unet:               # the initialiser: model=dann_fast's U-net
  depth: 2
  base_width: 16
  residual: true
  downscale: 4
unrolled:
  stages: 3         # refinement stages K
  width: 32         # hidden channels of every stage CNN
  layers: 3         # 3 x 3 convolutions per stage
  fold: 4           # stage CNNs run at 1/fold resolution on fold**2 channels (1: full resolution)
  tv: 0             # 1: each stage also sees the smoothed-TV gradient of x (TV-like structure inside stages)
  memory: 0         # state channels the stages carry from one to the next, as learned primal-dual (0: none)
  tv_stages: 0      # learned, spatially weighted TV-gradient steps at full resolution after the stages (0: none)
  tv_prox: 0        # n > 0: those stages are proximal steps, n weighted-TV dual (FGP) iterations each (0: gradient steps)
