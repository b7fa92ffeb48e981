# Unrolled proximal gradient (lift_dl/models/unrolled.py): the DANN fast model's A^T and U-net
# give x0, then K stages x <- x + CNN_k([x, c A^T (A x - y)]) at 1/2 resolution (pixel-unshuffled) with the
# camera's exact A / A^T and small bias-free CNNs. A model=dann_fast checkpoint initialises the
# U-net (trainer.init_from=FAST/checkpoints/best.ckpt); exports to ONNX with dense ops only.
name: unrolled
unet:               # the initialiser: model=dann_fast's U-net
  depth: 2
  base_width: 16
  residual: true
  downscale: 4
unrolled:
  stages: 3         # refinement stages K
  width: 24         # hidden channels of every stage CNN
  layers: 3         # 3 x 3 convolutions per stage
  fold: 2           # stage CNNs run at 1/fold resolution on fold**2 channels (1: full resolution)
