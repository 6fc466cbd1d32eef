# qd12: a 12 kg quadruped of the Unitree Go1 class, from published specifications (the sources are in
# assets/qd12/qd12.xml's header).  The MJCF is written the way MuJoCo Menagerie writes its models:
# a free joint, foot spheres with a site at each centre, its own floor, and the actuators in
# Unitree's order (FR, FL, RR, RL); the leg map below puts them in the paper's order by name.
name: qd12
asset: ../../assets/qd12/qd12.xml
trunk: trunk
legs:
  FL: {joints: [FL_hip_joint, FL_thigh_joint, FL_calf_joint], toe: FL_foot, end: front, side: left}
  RL: {joints: [RL_hip_joint, RL_thigh_joint, RL_calf_joint], toe: RL_foot, end: rear, side: left}
  FR: {joints: [FR_hip_joint, FR_thigh_joint, FR_calf_joint], toe: FR_foot, end: front, side: right}
  RR: {joints: [RR_hip_joint, RR_thigh_joint, RR_calf_joint], toe: RR_foot, end: rear, side: right}
# Joint speed limits (rad/s): the URDF's 30.1 for the abduction and thigh joints (unitree_ros
# go1_description/urdf/go1.urdf); the knee's 35.55 N m comes from the same 23.7 N m motor through a
# further 1.5:1 reduction, so its speed limit is 30.1 / 1.5 = 20.1.
velocity_limits: {hip_roll: 30.1, hip_pitch: 30.1, knee: 20.1}
# Gains of the replay's PD law (22): about half the paper's 230/230/300 and 5 (the mass ratio
# 12.0 / 26.3 kg is 0.46).  Measured, replaying each converged gait for 10 s (speed: replay / plan):
#   k_p 230/230/300 (the paper's): trot 0.6 m/s 0.664 / 0.6, amble 0.272 / 0.31
#   k_p 150/150/200:               trot 0.6 m/s 0.657 / 0.6, amble 0.308 / 0.31
#   k_p 120/120/160:               trot 0.6 m/s 0.646 / 0.6, amble 0.300 / 0.31 (20 s: the same)
#   k_p  84/ 84/110:               trot 0.6 m/s 0.614 / 0.6, amble 0.274 / 0.31
# all with k_d 5; every one of these replays survived.  At 120/120/160 both are within 8 % of the
# plan, the margin of `qdz reproduce` being 10 %.
replay:
  kp: {hip_roll: 120, hip_pitch: 120, knee: 160}
  kd: {hip_roll: 5, hip_pitch: 5, knee: 5}
