# @package _global_
# A 2D image per frame at one focus: load -> distortion -> refocus -> sinogram ->
# reconstruct (streamed into DIR/cube.h5) -> pictures (DIR/montage.png).
scene_name: planar
stages:
  load: true
  distortion: true      # streak_tform (transient captures only; a single line has no time axis)
  refocus: true
  sinogram: true
  reconstruct: true
  deconvolve: false     # Richardson-Lucy with the calibrated PSF -> DIR/cube_deconvolved.h5
  pictures: true
