# LiftGeometry preset; any LiftGeometry field may be overridden (camera.image_size=64).
preset: lift7_limited
image_size: 128
resampling: true
