# The towel workspace, in the UR5's base_link frame (not `base`, which is rotated pi about z).
# The table frame has its origin at the centre of the square region of interest (ROI) on the table
# surface, z up. Observations are height maps over the ROI: pixel (u, v) = (column, row); +u is
# table +x, +v is table -y (a map seen from above, row 0 at the far +y edge).
table_origin_in_base: [0.45, 0.0, 0.0]   # metres
table_yaw_in_base: 0.0                   # radians, rotation of the table frame about base_link z
roi_side_m: 0.5                          # side of the square ROI
image_size_px: 200                       # height map is image_size_px x image_size_px (2.5 mm/px)
