# @package _global_
# 4D (x, y, z, t): the volume stages per time bin, streamed over time rows.
scene_name: transient_volume
stages:
  load: true
  distortion: true
  depth: true
  pictures: true
