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
# go1_description/urdf/go1.urdf).  The knee's 35.55 N m (assets/qd12/qd12.xml) is 1.5 times the
# 23.7 N m of the URDF's motor; taking it as that motor behind a 1.5:1 reduction, the knee's speed
# limit is 30.1 / 1.5 = 20.1 (a derived bound, not a published one).
velocity_limits: {hip_roll: 30.1, hip_pitch: 30.1, knee: 20.1}
# Gains of the replay's PD law (22): about half the paper's 230/230/300 (the mass ratio 12.0 / 26.3
# kg is 0.46), k_d the paper's 5.  Measured, replaying the converged gaits of configs/qd12 (speed in
# m/s, replay / plan; every replay listed survived; 20 s where marked, else 10 s):
#   k_p 230/230/300 (the paper's): trot 0.3 0.305 / 0.3, trot 0.6 0.664 / 0.6, amble 0.272 / 0.31
#   k_p 150/150/200:               trot 0.3 0.288,       trot 0.6 0.657,       amble 0.308
#   k_p 135/135/180 (20 s):        trot 0.3 0.282,       trot 0.6 0.653,       amble 0.306
#   k_p 120/120/160 (20 s):        trot 0.3 0.273,       trot 0.6 0.646,       amble 0.300
#   k_p 100/100/130:               trot 0.3 0.257,       trot 0.6 0.630,       amble 0.286
# The paper's gains leave the amble 12 % and the 0.6 m/s trot 11 % off their plans, past the 10 %
# that `qdz reproduce` accepts; at 135/135/180 all three are within 9 % (-6 %, +9 %, -1 %).
# Foot-placement gains of the hzd controller [K_x, K_y] (s; qdz.sim.controllers.FootPlacement).
# The Vision 60's (-0.45, 0.3) topple every qd12 gait within 2.8-3.7 s.  Measured over 20 s
# (speed error in m/s, replay - plan; TO: steps ended by the timeout, not a touchdown):
#   K_y 0.3, K_x 0 (10 s): trot 0.3 falls at 4.7 s, trot 0.6 at 3.8 s
#   K_y 0.1:  K_x 0      -0.1     -0.2     -0.3
#     step           -0.012   -0.009   -0.007   -0.011 (13, 25, 28, 3 TO of ~110 steps)
#     trot 0.3       +0.008   +0.006   -0.000   -0.005
#     trot 0.6       +0.049   +0.036   +0.028   falls at 15.3 s
#     amble (0.31)   +0.040   +0.027   +0.019   +0.016
# K_x = -0.2 is the best speed on every gait that still walks all four (docs/decisions.md#
# hzd-foot-placement-per-robot).
replay:
  kp: {hip_roll: 135, hip_pitch: 135, knee: 180}
  kd: {hip_roll: 5, hip_pitch: 5, knee: 5}
  placement: [-0.2, 0.1]
