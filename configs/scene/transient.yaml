# @package _global_
# (x, y, t), as the LIF captures: the planar stages streamed over time rows, optional
# deconvolution, pictures with the MIP and time of peak (DIR/mip.png); depth per time
# bin is off (transient_volume has it on; +stages.depth=true forces it here).
scene_name: transient
stages:
  load: true
  distortion: true
  refocus: true
  sinogram: true
  reconstruct: true
  deconvolve: false
  pictures: true
  depth: false          # focal stack -> depth per time bin -> DIR/depth.h5
