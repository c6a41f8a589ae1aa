# Thesis chapter 3 setup (thesis §3.4; docs/models.md, "Scenarios"): three quadcopters in a linear formation,
# dt = 1 s, 5-35 m/s, 10 m safety margin, fixed obstacles and intruder aircraft. The
# thesis gives no coordinates; the layout is drawn at random within these limits.
defaults:
  - scenario_schema
  - _self_

family: encounter
dim: 3
n_uavs: [3, 3]
n_intruders: [1, 2]
n_boxes: [2, 3]
n_popups: [0, 0]
formation: linear
formation_spacing: 40.0
box_clearance: 10.0
uav_cruise: [20.0, 30.0]
