# @package _global_
# (x, y, t), as the LIF captures: the planar stages streamed over time rows, optional
# deconvolution, DIR/montage.png (frames, MIP, time of peak); depth per time
# bin is off (transient_volume has it on; +stages.depth=true forces it here).
scene_name: transient
stages:
  load: true
  distortion: true
  refocus: true
  sinogram: true
  reconstruct: true
  deconvolve: false
  depth: false          # focal stack -> depth per time bin -> DIR/depth.h5
  pictures: true
