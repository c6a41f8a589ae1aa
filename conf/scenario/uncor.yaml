# Encounters from the MIT Lincoln Laboratory uncorrelated encounter model (low-altitude,
# OpenSky-derived fixed-wing single-engine aircraft by default): one intruder per
# encounter, paired with a UAV's route as MIT LL's em-pairing-uncor-importancesampling
# pairs two aircraft, each encounter with its importance weight; the eval also flies
# `straight` on the same encounters and reports the risk ratio. Shipped model files
# (BSD-2-Clause, MIT; data/encounter_model/LICENSE): uncor_1200only_fwse_v1p2.txt,
# uncor_1200only_fwme_v1p2.txt, uncor_1200only_rotorcraft_v1p2.txt (50-5,000 ft AGL) and
# uncor_1200code_v2p1.txt (500-12,500 ft AGL; MIT LL pairs it with HMD bins
# [0, 500, 1500, 18240] ft, proportions [1, 0.8, 0.667], and VMD bins [0, 100, 500, 1500]
# ft, proportions [1, 0.667, 0.5]). Or point model_file at any file of that format.
# ownship: uav (the family's UAV route) or model (the chord of a track sampled from
# ownship_model_file, kept where a UAV can fly it: speed in uav_cruise, ends in
# uav_altitude, within the airspace).
defaults:
  - scenario_schema
  - _self_

family: uncor
dim: 3
horizon: 120
encounter_window: [0.5, 0.75]
n_uavs: [1, 1]
n_intruders: [1, 1]
n_boxes: [0, 0]
n_popups: [0, 0]
model_file: uncor_1200only_fwse_v1p2.txt
hmd_edges_ft: [0.0, 500.0, 1000.0, 2000.0]
hmd_proportions: [5.0, 1.0, 1.0]
vmd_edges_ft: [0.0, 100.0, 200.0, 300.0]
vmd_proportions: [5.0, 1.0, 1.0]
initial_separation_ft: [9114.0, 800.0]
ownship: uav
ownship_model_file: uncor_1200only_rotorcraft_v1p2.txt
