# 1200 x 800 block pallets of any make: EPAL and the common non-EPAL designs of that footprint
# (one-way / export pallets, reusable industrial copies), 9 blocks in a 3 x 3 grid.
# Design parameters (m) as [lo, nominal, hi] (models/pallet_family.py). Where the ranges come
# from: the EPAL drawing (EN 13698-1) is one corner of them (blocks 145 deep, 100 / 145 wide);
# makers' data sheets of non-EPAL 1200 x 800 block pallets list blocks of 75-145 mm face width
# and 80-145 mm depth (often 100 x 100 or 120 x 100), bottom boards 12-22 mm, blocks 70-100 mm
# high; the real-scan study of issue #11 found block faces narrower, blocks shallower and the
# middle and rear rows deeper than the EPAL drawing. The ranges below cover those; they are this
# project's reading, not a standard: measure your fleet's pallets and narrow them in a copy.
name: block-1200x800
description: 1200x800 block pallets of any make (EPAL and non-EPAL), new or used
source: 'EN 13698-1 (EPAL corner); makers'' data sheets of 1200x800 block pallets; issue #11 real scans'
appearance: {color_rgb: [0.74, 0.62, 0.44]}
design:
  length: [1.195, 1.2, 1.205]
  width: [0.795, 0.8, 0.805]
  row_depth_outer: [0.080, 0.115, 0.150]
  row_depth_middle: [0.080, 0.115, 0.150]
  column_width_outer: [0.075, 0.100, 0.145]
  column_width_centre: [0.080, 0.120, 0.150]
  middle_row_offset: [-0.030, 0.0, 0.030]
  bottom_board: [0.012, 0.018, 0.022]
  block_height: [0.070, 0.078, 0.100]
  cross_board: [0.015, 0.020, 0.024]
  deck_board: [0.015, 0.020, 0.024]
block_tolerance: 0.003
wear: {chipped_block: 0.25, missing_block: 0.03, displaced_board: 0.15}
faces: {"800": length, "1200": width}
