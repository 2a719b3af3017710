# Markers on every link of the test cabinet, plus a virtual revolute joint (an unknown marker angle).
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
virtual_joints:
  - {name: flag_angle, type: revolute, parent: slide, child: flag, xyz: [0.0, 0.05, 0.0], axis: [0, 1, 1], limits: [-1.0, 1.0]}
initial_guess:
  position: [0.0, 0.0, 1.0]
  quaternion_xyzw: [0, 0, 0, 1]
  joints: {hinge: 0.2, knob_turn: 0.5, tray: 0.1, flag_angle: 0.0}
