# Poor surveillance: NACp 8 (92.6 m), NACv 1, 1 s latency, 20 % dropouts in 6 s bursts, outliers.
defaults:
  - adsb_schema
  - _self_

nacp: 8
nacv: 1
latency_s: 1.0
dropout_rate: 0.2
burst_length_s: 6.0
outlier_prob: 0.01
