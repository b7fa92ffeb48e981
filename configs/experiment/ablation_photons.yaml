# @package _global_
# Supplementary Note 5.2: PSNR against photon level on the paper's camera.
#   python train.py -m experiment=ablation_photons hydra.sweep.dir=DIR
# (noise.photons=null is the noiseless arm)
defaults:
  - ablation_projections
  - _self_

camera:
  n_views: 7
  arrangement: limited

hydra:
  sweeper:
    params:
      camera.n_views: 7
      camera.arrangement: limited
      noise.photons: 4,16,64,256,null
