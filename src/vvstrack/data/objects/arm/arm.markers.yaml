# Identical rings on the four-joint arm of vvstrack's robot demo scene (arm.urdf), 0.5 mm proud of the
# boxes' faces. The base carries six (five on its front face, one on its left side), every other link two or three on
# faces that turn away from the camera as the arm yaws: rings leave the view and are hidden by the
# arm itself, and come back.
urdf: arm.urdf
defaults:
  type: whycon
  outer_diameter: 0.050
  inner_diameter: 0.020
markers:
  - {name: b0, link: base, xyz: [0.1505, -0.14, 0.055], normal: [1, 0, 0]}
  - {name: b1, link: base, xyz: [0.1505,  0.00, 0.055], normal: [1, 0, 0]}
  - {name: b2, link: base, xyz: [0.1505,  0.14, 0.055], normal: [1, 0, 0]}
  - {name: b3, link: base, xyz: [0.1505, -0.07, 0.145], normal: [1, 0, 0]}
  - {name: b4, link: base, xyz: [0.1505,  0.07, 0.145], normal: [1, 0, 0]}
  - {name: b5, link: base, xyz: [0.00, 0.2205, 0.10], normal: [0, 1, 0]}
  - {name: t0, link: turret, xyz: [0.0905, 0.0, 0.06], normal: [1, 0, 0]}
  - {name: t1, link: turret, xyz: [0.0, 0.0905, 0.06], normal: [0, 1, 0]}
  - {name: t2, link: turret, xyz: [0.0, -0.0905, 0.06], normal: [0, -1, 0]}
  - {name: u0, link: upper_arm, xyz: [0.0505, 0.0, 0.09], normal: [1, 0, 0]}
  - {name: u1, link: upper_arm, xyz: [0.0505, 0.0, 0.29], normal: [1, 0, 0]}
  - {name: u2, link: upper_arm, xyz: [0.0, 0.0505, 0.19], normal: [0, 1, 0]}
  - {name: u3, link: upper_arm, xyz: [0.0, -0.0505, 0.19], normal: [0, -1, 0]}
  - {name: f0, link: forearm, xyz: [0.0505, 0.0, 0.08], normal: [1, 0, 0]}
  - {name: f1, link: forearm, xyz: [0.0505, 0.0, 0.24], normal: [1, 0, 0]}
  - {name: f2, link: forearm, xyz: [0.0, 0.0505, 0.16], normal: [0, 1, 0]}
  - {name: f3, link: forearm, xyz: [0.0, -0.0505, 0.16], normal: [0, -1, 0]}
  - {name: h0, link: hand, xyz: [0.0605, 0.0, 0.05], normal: [1, 0, 0]}
  - {name: h1, link: hand, xyz: [0.0, 0.0605, 0.05], normal: [0, 1, 0]}
initial_guess:
  position: [0.0, 0.3, 1.7]
  quaternion_xyzw: [0.0, 0.0, 0.0, 1.0]
  joints: {yaw: 0.0, shoulder: 0.0, elbow: 0.0, wrist: 0.0}
