# Rings on the test hand: four on the palm, one on each finger segment (every one driven by "grip").
urdf: hand.urdf
defaults: {outer_diameter: 0.02, inner_diameter: 0.008}
markers:
  - {name: p0, link: palm, xyz: [-0.04, 0.04, 0.0105], normal: [0, 0, 1]}
  - {name: p1, link: palm, xyz: [0.04, 0.04, 0.0105], normal: [0, 0, 1]}
  - {name: p2, link: palm, xyz: [-0.04, -0.04, 0.0105], normal: [0, 0, 1]}
  - {name: p3, link: palm, xyz: [0.04, -0.04, 0.0105], normal: [0, 0, 1]}
  - {name: a, link: f1b, xyz: [0.02, 0.0, 0.01], normal: [0, 0, 1]}
  - {name: b, link: f1c, xyz: [0.02, 0.0, 0.01], normal: [0, 0, 1]}
  - {name: c, link: f2b, xyz: [0.01, 0.0, 0.01], normal: [0, 0, 1]}
initial_guess:
  position: [0.0, 0.0, 0.45]
  quaternion_xyzw: [1.0, 0.0, 0.0, 0.0]
  joints: {grip: 0.3}
