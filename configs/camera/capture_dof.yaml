# The authors' depth-of-field camera (../shared/lift-data/LIF/DOF_Ver/Calib_Res.mat, or
# $LIFT_DATA/LIF/...), at the shear the autofocus finds on its helical-fibre capture.
defaults:
  - capture
  - _self_
calibration: ${oc.env:LIFT_DATA,../shared/lift-data}/LIF/DOF_Ver/Calib_Res.mat
shear: 4.3
