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
