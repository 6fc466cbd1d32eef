# Vision 60 (Ghost Robotics), the paper's robot: see assets/vision60/vision60.xml.
name: vision60
asset: ../../assets/vision60/vision60.xml
scene: ../../assets/vision60/scene.xml
trunk: body
legs:
  FL: {joints: [fl_hip_roll, fl_hip_pitch, fl_knee], toe: toe0, end: front, side: left}
  RL: {joints: [rl_hip_roll, rl_hip_pitch, rl_knee], toe: toe1, end: rear, side: left}
  FR: {joints: [fr_hip_roll, fr_hip_pitch, fr_knee], toe: toe2, end: front, side: right}
  RR: {joints: [rr_hip_roll, rr_hip_pitch, rr_knee], toe: toe3, end: rear, side: right}
# Joint speed limits (rad/s), from the limits the GTDynamics vision60.urdf (the source of the
# asset's parameters) gives its joints: abduction 8.6, hip and knee 30.  The gait NLP bounds the
# joint rates by them (the paper's C5, "joint feasible space"); `qdz validate` checks them
# (docs/decisions.md#velocity-limits).
velocity_limits: {hip_roll: 8.6, hip_pitch: 30.0, knee: 30.0}
# The robot of the paper's Tables I and II: `qdz reproduce` sets its gaits beside the paper's numbers.
paper: true
