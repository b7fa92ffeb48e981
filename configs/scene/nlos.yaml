# @package _global_
# Non-line-of-sight (lift_dl.nlos): wall cube (distortion, sinograms, FISTA-TV per time bin,
# unwarp) -> phasor field -> hidden volume (DIR/hidden.h5) -> pictures (DIR/hidden.png).
scene_name: nlos
stages:
  load: true
  wall: true
  phasor: true
  pictures: true
