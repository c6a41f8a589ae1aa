# Constant-velocity Kalman filter fusing reported position and velocity.
defaults:
  - tracking_schema
  - _self_

model: cv
