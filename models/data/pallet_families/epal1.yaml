# EUR/EPAL 1 block pallets within their tolerances (the drawing itself: models/data/pallets/epal.yaml).
# Design parameters (m) as [lo, nominal, hi]; rows run across the 1200 mm length x_B, columns
# along it (see models/pallet_family.py). Nominal: EN 13698-1 (blocks 145 deep; 100 / 145 / 100
# wide; 78 high; boards 22 thick). Ranges: the overall +-3 mm of EN 13698-1 taken for the
# footprint and +-3 mm for each block dimension and position; that block-level figure is this
# project's assumption (the standard tolerances the assembled pallet), as is the wear
# (chipped blocks are the most common defect in EPAL's repair classes; rates assumed).
name: epal1
description: EUR/EPAL 1 1200x800 block pallets within tolerance, new or used
source: 'EN 13698-1:2003 nominal and overall tolerance; per-block ranges and wear rates assumed'
appearance: {color_rgb: [0.76, 0.62, 0.42]}
design:
  length: [1.197, 1.2, 1.203]
  width: [0.797, 0.8, 0.803]
  row_depth_outer: [0.142, 0.145, 0.148]
  row_depth_middle: [0.142, 0.145, 0.148]
  column_width_outer: [0.097, 0.100, 0.103]
  column_width_centre: [0.142, 0.145, 0.148]
  middle_row_offset: [-0.003, 0.0, 0.003]
  bottom_board: [0.020, 0.022, 0.024]
  block_height: [0.075, 0.078, 0.081]
  cross_board: [0.020, 0.022, 0.024]
  deck_board: [0.020, 0.022, 0.024]
block_tolerance: 0.001
wear: {chipped_block: 0.15, missing_block: 0.02, displaced_board: 0.10}
faces: {"800": length, "1200": width}
