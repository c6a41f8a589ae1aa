# Constant-acceleration Kalman filter (white jerk), position reports only.
defaults:
  - tracking_schema
  - _self_

model: ca
use_velocity: false
accel_psd_h: 0.05
accel_psd_v: 0.01
# position-only CA needs more reports than CV before its acceleration means anything
established_after: 10
