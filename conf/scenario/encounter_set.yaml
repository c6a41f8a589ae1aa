# The encounters of MIT Lincoln Laboratory's encounter generation tool (em-pairing-uncor-
# importancesampling with outputTrajectories = 1): a folder of ID.txt trajectory files and
# their weights (metaData.mat, or metadata.csv with columns id, w). The UAV flies each
# ownship's route (its start to its end at its mean speed, centred on the airspace), the
# intruder its track; the eval also flies `straight` and reports the risk ratio. A set
# whose ownships a UAV cannot fly (speed, extent, altitude) is one line naming the limit
# to widen (scenario.vehicle.*, scenario.airspace).
defaults:
  - scenario_schema
  - _self_

family: encounter_set
encounter_set: ???
dim: 3
horizon: 60
n_uavs: [1, 1]
n_intruders: [1, 1]
n_boxes: [0, 0]
n_popups: [0, 0]
