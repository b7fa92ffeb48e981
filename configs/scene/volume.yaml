# @package _global_
# Static 3D (x, y, z), as SpotPattern: focal stack -> denoising -> focus measure -> depth map
# and all-in-focus image (lift_dl.lightfield, streamed) -> DIR/depth.h5, DIR/depth.png.
scene_name: volume
stages:
  load: true
  distortion: false
  depth: true
  pictures: true
depth:
  denoise: gaussian
  stack: true
