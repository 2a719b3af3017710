# The paper's range of viewpoints for `vvstrack design` on the printer: the demo's head camera
# (vvstrack.sim.scenario.oblique_view: F_o 0.75 m ahead, seen 30 degrees from above, yawed 12 degrees),
# turned +-20 degrees in azimuth and elevation about the point of its optical axis at F_o's depth.
# Coordinates are in F_o (the printer's front face frame: x right, y down, z into the printer).
grid:
  target: [-0.02928, -0.10702, 0.05458]     # on the head camera's optical axis
  up: [0.0, -0.86603, 0.5]                  # the head camera's image "up"
  front: [0.15588, -0.36680, -0.63532]      # from the target towards the head camera
  distance: [0.75, 0.75, 1]
  azimuth_deg: [-20, 20, 5]
  elevation_deg: [-20, 20, 5]
# the drawer closed, half and fully open; the drawer rings 0.20 m apart (the paper's)
configurations:
  - {rack: 0.0, drawer_marker_distance: 0.2}
  - {rack: 0.1, drawer_marker_distance: 0.2}
  - {rack: 0.2, drawer_marker_distance: 0.2}
