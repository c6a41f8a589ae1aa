# The recording's own reports (scenario=replay only): its report times, gaps and values
# go to the tracker as they are (stale repeats of a position dropped); NACp 8 / NACv 2
# set the noise the tracker assumes (real OpenSky positions jitter by tens of metres).
defaults:
  - adsb_schema
  - _self_

source: recorded
nacp: 8
nacv: 2
