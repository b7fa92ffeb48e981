# Monitor-captured pairs (lift_dl/data/monitor.py): displayed images + recorded sensor lines.
# images: folder of png/tif/npy, or a .npy/.h5 stack; measurements: .npy/.h5 of sensor
# lines (K, sensor_length) or sinograms (K, V, B); geometry: .json/.yaml, null = the camera config.
name: captured
images: null
measurements: null
geometry: null
labels: null
gain: fit
