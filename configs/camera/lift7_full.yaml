# LiftGeometry preset; any LiftGeometry field may be overridden (camera.image_size=64).
preset: lift7_full
image_size: 128
resampling: true
