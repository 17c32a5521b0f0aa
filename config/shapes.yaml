# Peg/hole shapes of the cell. Every outline is the PEG cross-section in the peg (tool) frame,
# millimetres, star-shaped about the origin (the peg axis); the hole is derived from it
# (mirrored, because the tool points down, and offset outward by clearance/2 per side).
# Any such polygon works: add an entry with polygon_mm: [[x, y], ...].
defaults:
  clearance_mm: 0.2     # total, as in the paper (0.1 mm per side)
  depth_mm: 20.0        # hole depth
  peg_length_mm: 50.0   # peg length below the gripper fingers
shapes:
  rect:
    polygon_mm: [[15.0, 10.0], [-15.0, 10.0], [-15.0, -10.0], [15.0, -10.0]]
  triangle:
    regular: {sides: 3, circumradius_mm: 20.0, rotation_deg: 90.0}
  pentagon:
    regular: {sides: 5, circumradius_mm: 17.0, rotation_deg: 90.0}
  hexagon:
    regular: {sides: 6, circumradius_mm: 16.0}
  star:
    star: {points: 5, outer_radius_mm: 20.0, inner_radius_mm: 10.0, rotation_deg: 90.0}
