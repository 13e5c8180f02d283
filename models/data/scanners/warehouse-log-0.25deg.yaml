# The scanner of the public warehouse log of real pallet scans (issue #11), as the issue
# describes its data: 0.25 deg beams, ranges quantized to 1 cm, 10-12 mm range noise on block
# faces, mixed pixels on about a quarter of the beams across a depth step > 0.2 m. The field of
# view, rate and range limits are those of the common 0.25 deg class (Hokuyo UST-10LX data
# sheet): a profile to measure the finder on data like the log's, not a data-sheet model.
name: warehouse-log-0.25deg
aliases: [log-0.25deg]
description: 270 deg, 0.25 deg, 1 cm range steps (the real-scan log's profile, issue #11)
angle_min: -2.356194490192345     # rad (-135 deg)
angle_increment: 0.004363323129985824  # rad (0.25 deg)
num_beams: 1081
scan_rate_hz: 40.0
range_min: 0.06                   # m
range_max: 10.0                   # m
beam_divergence: 0.0044           # rad (assumption, about the beam spacing)
noise:
  range_sigma: 0.011              # m, 10-12 mm on block faces (issue #11)
  range_bias: 0.0
  quantization: 0.01              # m, the log's range steps (issue #11)
  mixed_pixel_prob: 0.25          # about 24 % of beams across a step > 0.2 m (issue #11)
  mixed_pixel_min_gap: 0.05
  dropout_prob: 0.002
source: "issue 11 (the real-scan log's statistics); FOV and range from the Hokuyo UST-10LX
  specification sheet"
