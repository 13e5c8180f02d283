# Light one-way (export, "disposable") 1200 x 800 block pallets: small blocks (often chipboard
# or 75-100 mm sawn blocks), thin boards. Design parameters (m) as [lo, nominal, hi]
# (models/pallet_family.py); makers' data sheets of one-way pallets; ranges assumed. Its ranges
# lie inside block-1200x800's, so a finder looking for that family finds these too.
name: oneway-1200x800
description: light one-way 1200x800 block pallets (small blocks, thin boards)
source: 'makers'' data sheets of one-way 1200x800 block pallets (ranges assumed)'
appearance: {color_rgb: [0.80, 0.70, 0.52]}
design:
  length: [1.195, 1.2, 1.205]
  width: [0.795, 0.8, 0.805]
  row_depth_outer: [0.080, 0.090, 0.100]
  row_depth_middle: [0.080, 0.090, 0.100]
  column_width_outer: [0.075, 0.085, 0.100]
  column_width_centre: [0.080, 0.090, 0.100]
  middle_row_offset: [-0.020, 0.0, 0.020]
  bottom_board: [0.012, 0.015, 0.018]
  block_height: [0.075, 0.080, 0.095]
  cross_board: [0.015, 0.016, 0.018]
  deck_board: [0.015, 0.016, 0.018]
block_tolerance: 0.003
wear: {chipped_block: 0.3, missing_block: 0.05, displaced_board: 0.2}
faces: {"800": length, "1200": width}
