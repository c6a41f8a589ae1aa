# Interacting multiple model: constant velocity and coordinated turns at ±1.5 and ±3 °/s,
# mixed by a Markov chain that stays in a mode with probability 0.99 per step, fusing
# reported position and velocity (docs/models.md, "IMM tracking").
defaults:
  - tracking_schema
  - _self_

model: imm
turn_rates_deg: [0.0, 1.5, -1.5, 3.0, -3.0]
mode_stay: 0.99
