# The test cabinet (cabinet.markers.yaml's ten rings) with ten more where a user would glue them so that
# they leave the front plane (issue 26: calibrate --intrinsics from a walkaround): six on the door, towards
# its corners (the door swings open and shut during the walk, turning them out of the front plane), and
# one near a front and one near a back corner of each side face (the body taken as a box x -0.15..0.2,
# y -0.15..0.15, z -0.2..0.2, its front at x = 0.2). The 20 s walkaround's fx one-sigma: 0.041 % (front
# rings only: 0.11 %).
urdf: cabinet.urdf
base_frame:
  parent: body
  xyz: [0.2, 0.0, 0.0]
  rpy: [0.2, -0.1, 0.4]
markers:
  - {name: b0, link: body, xyz: [0.2, -0.1, 0.15], normal: [1, 0, 0]}
  - {name: b1, link: body, xyz: [0.2, 0.1, 0.15], normal: [1, 0, 0]}
  - {name: b2, link: body, xyz: [0.2, -0.1, -0.15], normal: [1, 0, 0]}
  - {name: b3, link: body, xyz: [0.2, 0.12, -0.1], normal: [1, 0, 0]}
  - {name: d0, link: door, xyz: [0.02, 0.1, 0.05], normal: [1, 0, 0]}
  - {name: d1, link: door, xyz: [0.02, 0.2, -0.05], normal: [1, 0, 0]}
  - {name: k0, link: knob, xyz: [0.03, 0.0, 0.01], normal: [0, 0, 1]}
  - {name: k1, link: knob, xyz: [-0.02, 0.025, 0.01], normal: [0, 0, 1]}
  - {name: s0, link: slide, xyz: [0.05, 0.0, 0.02], normal: [1, 0, 0]}
  - {name: f0, link: flag, xyz: [0.04, 0.0, 0.0], normal: [1, 0, 0]}
  - {name: d2, link: door, xyz: [0.02, 0.04, 0.15], normal: [1, 0, 0]}
  - {name: d3, link: door, xyz: [0.02, 0.2, 0.17], normal: [1, 0, 0]}
  - {name: d4, link: door, xyz: [0.02, 0.04, -0.15], normal: [1, 0, 0]}
  - {name: d5, link: door, xyz: [0.02, 0.22, -0.15], normal: [1, 0, 0]}
  - {name: d6, link: door, xyz: [0.02, 0.13, 0.17], normal: [1, 0, 0]}
  - {name: d7, link: door, xyz: [0.02, 0.13, -0.17], normal: [1, 0, 0]}
  - {name: r0, link: body, xyz: [0.15, 0.15, 0.15], normal: [0, 1, 0]}
  - {name: r1, link: body, xyz: [-0.12, 0.15, -0.15], normal: [0, 1, 0]}
  - {name: l0, link: body, xyz: [0.15, -0.15, 0.15], normal: [0, -1, 0]}
  - {name: l1, link: body, xyz: [-0.12, -0.15, -0.15], normal: [0, -1, 0]}
virtual_joints:
  - {name: flag_angle, type: revolute, parent: slide, child: flag, xyz: [0.0, 0.05, 0.0], axis: [0, 1, 1], limits: [-1.0, 1.0]}
initial_guess:
  position: [0.0, 0.0, 1.0]
  quaternion_xyzw: [0, 0, 0, 1]
  joints: {hinge: 0.2, knob_turn: 0.5, tray: 0.1, flag_angle: 0.0}
