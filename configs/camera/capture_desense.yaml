# The authors' depth-sense camera (../shared/lift-data/LIF/DeSense_Ver/Calib_Res.mat), at
# the shear the autofocus finds on its helical-fibre capture.
defaults:
  - capture
  - _self_
calibration: ${oc.env:LIFT_DATA,../shared/lift-data}/LIF/DeSense_Ver/Calib_Res.mat
shear: -1.5
