# A calibrated LIFT camera built from the authors' Calib_Res exactly as the capture path
# (lift reconstruct on a .mat) builds it: angles, sub-image centres, window widths,
# resampling, measured bins and the field-of-view disc (lift_dl.io.capture.capture_geometry).
#   python train.py camera=capture camera.calibration=PATH/Calib_Res.mat camera.shear=4.3 ...
# N is the calibration's 2*round(Reg_Size/2) (180 DOF, 182 depth-sense); the DANN pads it
# to the U-net's multiple and crops back.
calibration: ???
shear: 0.0             # refocus shear (sensor pixels per lenslet step) the camera is used at
sensor_length: 1344    # pixels on the streak camera's sensor line
depth: null            # column of cntx_depth for the centres (null: sub_img_cnt)
resample_windows: false
