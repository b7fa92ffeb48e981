# DANN: matched A^T (fixed) -> U-net with conv-BN-ReLU blocks and skip connections.
unet:
  depth: 3          # pooling stages; camera.image_size must be divisible by downscale * 2**depth
  base_width: 16    # channels of the first stage, doubled per stage
  residual: true    # the U-net predicts a correction to the normalised back-projection
  downscale: 1      # >1: stages run at 1/downscale resolution on pixel-unshuffled channels
  head_kernel: 1    # side of the last convolution (odd); 3: each output block also reads its 8 neighbours
learn_view_weights: false  # a learnable positive weight per view before A^T
