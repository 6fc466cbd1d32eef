<!--
  qd12: a 12 kg quadruped of the Unitree Go1 class, written from published specifications with
  primitive geoms (no meshes).  It is not Unitree's model; its numbers come from:

  * unitreerobotics/unitree_ros, robots/go1_description/urdf/go1.urdf (Unitree's published URDF):
    trunk 5.204 kg, CoM (0.0223, 0.002, -0.0005), inertia diagonal (0.01684, 0.06561, 0.07427);
    hip (abduction) joints at (+-0.1881, +-0.04675, 0), hip link 0.591 kg; thigh joint 0.08 m out
    from the hip joint, thigh link 0.92 kg; thigh 0.213 m and calf 0.213 m (hip-pitch joint to knee,
    knee to foot centre); calf 0.131 kg, foot 0.06 kg, foot collision sphere radius 0.02;
    joint limits: abduction +-1.0472, thigh -0.6632 to 2.9671, calf -2.7227 to -0.8378 rad;
    effort limit 23.7 N m, velocity limit 30.1 rad/s; joint damping 0.01, friction 0.2.
  * Unitree's Go1 specification: about 12 kg.  Knee torque 35.55 N m, MuJoCo Menagerie's
    unitree_go1/go1.xml's knee forcerange (1.5 times the URDF's 23.7 N m).
  * MuJoCo Menagerie's unitree_go1/go1.xml for the way the model is written: a free joint on the
    trunk, default classes per joint type, foot spheres, collision and visual geom classes, a
    `home` keyframe, actuators in Unitree's order (FR, FL, RR, RL; each hip, thigh, calf), joint
    armature 0.01 kg m^2.

  Simplifications, all left/right mirror symmetric (qdz derives its mirror map from the joint axes
  and anchors and checks them to 1e-6):
  * Inertias are the URDF's diagonal terms; its products of inertia (at most 0.00046 kg m^2, the
    trunk's ixy) are dropped.  The trunk's CoM is put on the centreline (the URDF's y = 0.002 is
    dropped); the hip's and thigh's CoM offsets in y are mirrored between left and right.
  * Each calf body carries the calf and the foot: 0.191 kg at (0.00431, 0, -0.15077), inertia
    diagonal (0.003288, 0.003306, 0.0000415), the parallel-axis sum of the URDF's two links (the
    calf's CoM y = 0.0013 is dropped).
  * Total mass 5.204 + 4 (0.591 + 0.92 + 0.191) = 12.012 kg.
  * Joint damping 0.1 N m s/rad: ten times the URDF's 0.01, far below Menagerie's 2 (abduction 1),
    which at the swing's 10-20 rad/s takes 20-40 N m, more than the 23.7 N m hip motor has.  No
    friction loss (the URDF's 0.2 N m): Coulomb friction is not smooth, and the gait NLP's dynamics
    (eq. (1) of Ma & Ames, ICRA 2020) have no term for it.
  * Foot contact: condim 3 (point contact with Coulomb friction, the contact model of the gait NLP),
    friction 0.6 (the paper's friction coefficient), not Menagerie's condim 6 with 0.8.

  Coordinates: the free joint, then per leg abduction (about x), thigh (about y), calf (about y).
  Thigh angle 0 hangs the leg straight down; positive thigh swings the foot backwards; the calf
  angle is negative, folding the calf forwards, so the knee points backwards on all four legs.
  Each foot is a sphere (radius 0.02) with a site `<leg>_foot` at its centre, the point the gait
  NLP places on the floor; the floor plane at z = 0 is part of this file.
-->
<mujoco model="qd12">
  <compiler angle="radian" autolimits="true"/>

  <option cone="elliptic" impratio="100"/>

  <default>
    <default class="qd12">
      <geom friction="0.6" margin="0.001" condim="1"/>
      <joint axis="0 1 0" damping="0.1" armature="0.01"/>
      <motor ctrlrange="-23.7 23.7"/>
      <site size="0.005" group="5"/>
      <default class="abduction">
        <joint axis="1 0 0" range="-1.0472 1.0472"/>
      </default>
      <default class="hip">
        <joint range="-0.6632 2.9671"/>
      </default>
      <default class="knee">
        <joint range="-2.7227 -0.8378"/>
        <motor ctrlrange="-35.55 35.55"/>
      </default>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" density="0" material="dark"/>
        <default class="visual_foot">
          <geom type="sphere" size="0.02" pos="0 0 -0.213" material="black"/>
        </default>
      </default>
      <default class="collision">
        <geom group="3" density="0"/>
        <default class="hip_collision">
          <geom type="cylinder" size="0.046 0.02" quat="1 1 0 0"/>
        </default>
        <default class="shoulder_left">
          <geom type="cylinder" size="0.041 0.016" pos="0 0.08 0" quat="1 1 0 0"/>
        </default>
        <default class="shoulder_right">
          <geom type="cylinder" size="0.041 0.016" pos="0 -0.08 0" quat="1 1 0 0"/>
        </default>
        <default class="thigh">
          <geom type="box" size="0.017 0.01225 0.0915" pos="0 0 -0.1065"/>
        </default>
        <default class="calf">
          <geom type="capsule" size="0.008" fromto="0 0 0 0 0 -0.19"/>
        </default>
        <default class="foot">
          <geom type="sphere" size="0.02" pos="0 0 -0.213" priority="1" condim="3"
            friction="0.6 0.005 0.0001"/>
        </default>
      </default>
      <default class="foot_site">
        <site pos="0 0 -0.213" type="sphere" size="0.005"/>
      </default>
    </default>
  </default>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4"
      rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5" reflectance="0.2"/>
    <material name="dark" rgba="0.2 0.2 0.22 1"/>
    <material name="metal" rgba="0.7 0.72 0.75 1"/>
    <material name="black" rgba="0.05 0.05 0.05 1"/>
  </asset>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="groundplane" condim="3"
      friction="0.6 0.005 0.0001"/>

    <body name="trunk" pos="0 0 0.285" childclass="qd12">
      <inertial pos="0.0223 0 -0.0005" mass="5.204" diaginertia="0.01684 0.06561 0.07427"/>
      <freejoint/>
      <geom class="visual" type="box" size="0.1881 0.04675 0.057"/>
      <geom name="trunk" class="collision" type="box" size="0.1881 0.04675 0.057"/>
      <site name="imu" pos="0 0 0"/>

      <body name="FR_hip" pos="0.1881 -0.04675 0">
        <inertial pos="-0.00541 0.00074 0" mass="0.591" diaginertia="0.000374 0.000636 0.000458"/>
        <joint name="FR_hip_joint" class="abduction"/>
        <geom class="visual" type="cylinder" size="0.046 0.02" quat="1 1 0 0" material="metal"/>
        <geom class="hip_collision"/>
        <geom class="shoulder_right"/>
        <body name="FR_thigh" pos="0 -0.08 0">
          <inertial pos="-0.003468 0.018947 -0.032736" mass="0.92" diaginertia="0.005852 0.005596 0.001072"/>
          <joint name="FR_thigh_joint" class="hip"/>
          <geom class="visual" type="box" size="0.017 0.01225 0.1065" pos="0 0 -0.1065"/>
          <geom class="thigh"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <inertial pos="0.00431 0 -0.15077" mass="0.191" diaginertia="0.003288 0.003306 0.0000415"/>
            <joint name="FR_calf_joint" class="knee"/>
            <geom class="visual" type="capsule" size="0.008" fromto="0 0 0 0 0 -0.213"/>
            <geom class="calf"/>
            <geom class="visual_foot"/>
            <geom name="FR" class="foot"/>
            <site name="FR_foot" class="foot_site"/>
          </body>
        </body>
      </body>

      <body name="FL_hip" pos="0.1881 0.04675 0">
        <inertial pos="-0.00541 -0.00074 0" mass="0.591" diaginertia="0.000374 0.000636 0.000458"/>
        <joint name="FL_hip_joint" class="abduction"/>
        <geom class="visual" type="cylinder" size="0.046 0.02" quat="1 1 0 0" material="metal"/>
        <geom class="hip_collision"/>
        <geom class="shoulder_left"/>
        <body name="FL_thigh" pos="0 0.08 0">
          <inertial pos="-0.003468 -0.018947 -0.032736" mass="0.92" diaginertia="0.005852 0.005596 0.001072"/>
          <joint name="FL_thigh_joint" class="hip"/>
          <geom class="visual" type="box" size="0.017 0.01225 0.1065" pos="0 0 -0.1065"/>
          <geom class="thigh"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <inertial pos="0.00431 0 -0.15077" mass="0.191" diaginertia="0.003288 0.003306 0.0000415"/>
            <joint name="FL_calf_joint" class="knee"/>
            <geom class="visual" type="capsule" size="0.008" fromto="0 0 0 0 0 -0.213"/>
            <geom class="calf"/>
            <geom class="visual_foot"/>
            <geom name="FL" class="foot"/>
            <site name="FL_foot" class="foot_site"/>
          </body>
        </body>
      </body>

      <body name="RR_hip" pos="-0.1881 -0.04675 0">
        <inertial pos="0.00541 0.00074 0" mass="0.591" diaginertia="0.000374 0.000636 0.000458"/>
        <joint name="RR_hip_joint" class="abduction"/>
        <geom class="visual" type="cylinder" size="0.046 0.02" quat="1 1 0 0" material="metal"/>
        <geom class="hip_collision"/>
        <geom class="shoulder_right"/>
        <body name="RR_thigh" pos="0 -0.08 0">
          <inertial pos="-0.003468 0.018947 -0.032736" mass="0.92" diaginertia="0.005852 0.005596 0.001072"/>
          <joint name="RR_thigh_joint" class="hip"/>
          <geom class="visual" type="box" size="0.017 0.01225 0.1065" pos="0 0 -0.1065"/>
          <geom class="thigh"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <inertial pos="0.00431 0 -0.15077" mass="0.191" diaginertia="0.003288 0.003306 0.0000415"/>
            <joint name="RR_calf_joint" class="knee"/>
            <geom class="visual" type="capsule" size="0.008" fromto="0 0 0 0 0 -0.213"/>
            <geom class="calf"/>
            <geom class="visual_foot"/>
            <geom name="RR" class="foot"/>
            <site name="RR_foot" class="foot_site"/>
          </body>
        </body>
      </body>

      <body name="RL_hip" pos="-0.1881 0.04675 0">
        <inertial pos="0.00541 -0.00074 0" mass="0.591" diaginertia="0.000374 0.000636 0.000458"/>
        <joint name="RL_hip_joint" class="abduction"/>
        <geom class="visual" type="cylinder" size="0.046 0.02" quat="1 1 0 0" material="metal"/>
        <geom class="hip_collision"/>
        <geom class="shoulder_left"/>
        <body name="RL_thigh" pos="0 0.08 0">
          <inertial pos="-0.003468 -0.018947 -0.032736" mass="0.92" diaginertia="0.005852 0.005596 0.001072"/>
          <joint name="RL_thigh_joint" class="hip"/>
          <geom class="visual" type="box" size="0.017 0.01225 0.1065" pos="0 0 -0.1065"/>
          <geom class="thigh"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <inertial pos="0.00431 0 -0.15077" mass="0.191" diaginertia="0.003288 0.003306 0.0000415"/>
            <joint name="RL_calf_joint" class="knee"/>
            <geom class="visual" type="capsule" size="0.008" fromto="0 0 0 0 0 -0.213"/>
            <geom class="calf"/>
            <geom class="visual_foot"/>
            <geom name="RL" class="foot"/>
            <site name="RL_foot" class="foot_site"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor class="abduction" name="FR_hip" joint="FR_hip_joint"/>
    <motor class="hip" name="FR_thigh" joint="FR_thigh_joint"/>
    <motor class="knee" name="FR_calf" joint="FR_calf_joint"/>
    <motor class="abduction" name="FL_hip" joint="FL_hip_joint"/>
    <motor class="hip" name="FL_thigh" joint="FL_thigh_joint"/>
    <motor class="knee" name="FL_calf" joint="FL_calf_joint"/>
    <motor class="abduction" name="RR_hip" joint="RR_hip_joint"/>
    <motor class="hip" name="RR_thigh" joint="RR_thigh_joint"/>
    <motor class="knee" name="RR_calf" joint="RR_calf_joint"/>
    <motor class="abduction" name="RL_hip" joint="RL_hip_joint"/>
    <motor class="hip" name="RL_thigh" joint="RL_thigh_joint"/>
    <motor class="knee" name="RL_calf" joint="RL_calf_joint"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0 0.285 1 0 0 0 0 0.9 -1.8 0 0.9 -1.8 0 0.9 -1.8 0 0.9 -1.8"
      ctrl="0 0 0 0 0 0 0 0 0 0 0 0"/>
  </keyframe>
</mujoco>
