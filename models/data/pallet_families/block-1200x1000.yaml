# 1200 x 1000 block pallets (ISO 6780's 1200 x 1000 footprint: "industrial" / EUR 3-size block
# pallets of many makes), 9 blocks in a 3 x 3 grid, seen from the 1000 face (across the width)
# or the 1200 face. Design parameters (m) as [lo, nominal, hi] (models/pallet_family.py).
# Footprint: ISO 6780 (1200 x 1000, +-3 mm taken as +-5 mm for used pallets). Blocks: makers'
# data sheets list 100-145 mm faces and 100-145 mm depths, the outer columns often narrower;
# the ranges are this project's reading, not a standard.
name: block-1200x1000
description: 1200x1000 block pallets of any make (ISO 6780 footprint), new or used
source: 'ISO 6780 footprint; makers'' data sheets of 1200x1000 block pallets (ranges assumed)'
appearance: {color_rgb: [0.72, 0.60, 0.42]}
design:
  length: [1.195, 1.2, 1.205]
  width: [0.995, 1.0, 1.005]
  row_depth_outer: [0.090, 0.120, 0.150]
  row_depth_middle: [0.090, 0.120, 0.150]
  column_width_outer: [0.090, 0.120, 0.150]
  column_width_centre: [0.090, 0.130, 0.150]
  middle_row_offset: [-0.030, 0.0, 0.030]
  bottom_board: [0.015, 0.020, 0.022]
  block_height: [0.075, 0.078, 0.100]
  cross_board: [0.018, 0.022, 0.024]
  deck_board: [0.018, 0.022, 0.024]
block_tolerance: 0.003
wear: {chipped_block: 0.25, missing_block: 0.03, displaced_board: 0.15}
faces: {"1000": length, "1200": width}
