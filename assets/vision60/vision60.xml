<!--
  Vision 60 (Ghost Robotics), 26.3 kg, built from the public FROST-era URDF parameters
  (GTDynamics vision60.urdf, "ngr_simple"); see qdz DESIGN notes section 1.

  Coordinates q (18) = qpos: base x, y, z (slides), yaw, pitch, roll (hinges about z, y, x:
  intrinsic Z-Y-X Euler angles), then hip roll, hip pitch, knee for legs 0 (FL), 1 (RL), 2 (FR),
  3 (RR).  The 12 actuators are declared in the same order; actuator force = joint torque (gear 1).
  Knee angle 0 is the straight leg; positive knee folds the lower leg backwards.
  Each toe is a site at the contact point plus a sphere of radius 0.02 centred on it: scene.xml puts
  the floor at z = -0.02, so that toe-site height 0 means touching the floor.
-->
<mujoco model="vision60">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <joint damping="0" armature="0" frictionloss="0"/>
    <motor ctrlrange="-87.5 87.5"/>
    <geom contype="0" conaffinity="0" density="0" rgba="0.35 0.35 0.38 1"/>
    <default class="toe">
      <geom type="sphere" size="0.02" contype="2" conaffinity="1" condim="3" friction="0.6 0.005 0.0001" rgba="0.1 0.1 0.1 1"/>
    </default>
  </default>
  <worldbody>
    <body name="body" pos="0 0 0">
      <joint name="base_x" type="slide" axis="1 0 0"/>
      <joint name="base_y" type="slide" axis="0 1 0"/>
      <joint name="base_z" type="slide" axis="0 0 1"/>
      <joint name="base_yaw" type="hinge" axis="0 0 1"/>
      <joint name="base_pitch" type="hinge" axis="0 1 0"/>
      <joint name="base_roll" type="hinge" axis="1 0 0"/>
      <inertial pos="0 0 0" mass="12" diaginertia="0.0986 0.8105 0.8369"/>
      <geom name="trunk" type="box" size="0.44 0.125 0.095" contype="2" conaffinity="1" rgba="0.55 0.55 0.6 1"/>
      <site name="imu" pos="0 0 0" size="0.01"/>
      <body name="fl_hip" pos="0.325 0.1575 0">
        <joint name="fl_hip_roll" type="hinge" axis="1 0 0" range="-0.43 0.43"/>
        <inertial pos="0 0 0" mass="2.75" diaginertia="0.00891458 0.0100573 0.01533698"/>
        <geom type="box" size="0.0975 0.085 0.05"/>
        <body name="fl_upper" pos="-0.0975 0 0">
          <joint name="fl_hip_pitch" type="hinge" axis="0 1 0" range="-3.14159265358979 3.14159265358979"/>
          <inertial pos="0 0 -0.125" mass="0.625" diaginertia="0.0040625 0.0040625 0.0003125"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.25" size="0.03"/>
          <body name="fl_lower" pos="0 0 -0.25">
            <joint name="fl_knee" type="hinge" axis="0 1 0" range="0 3.14159265358979"/>
            <inertial pos="0 0 -0.14" mass="0.2" diaginertia="0.0013127167 0.0013127167 0.0000121"/>
            <geom type="capsule" fromto="0 0 0 0 0 -0.28" size="0.015"/>
            <geom name="fl_toe" class="toe" pos="0 0 -0.28"/>
            <site name="toe0" pos="0 0 -0.28" size="0.005"/>
          </body>
        </body>
      </body>
      <body name="rl_hip" pos="-0.325 0.1575 0">
        <joint name="rl_hip_roll" type="hinge" axis="1 0 0" range="-0.43 0.43"/>
        <inertial pos="0 0 0" mass="2.75" diaginertia="0.00891458 0.0100573 0.01533698"/>
        <geom type="box" size="0.0975 0.085 0.05"/>
        <body name="rl_upper" pos="-0.0975 0 0">
          <joint name="rl_hip_pitch" type="hinge" axis="0 1 0" range="-3.14159265358979 3.14159265358979"/>
          <inertial pos="0 0 -0.125" mass="0.625" diaginertia="0.0040625 0.0040625 0.0003125"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.25" size="0.03"/>
          <body name="rl_lower" pos="0 0 -0.25">
            <joint name="rl_knee" type="hinge" axis="0 1 0" range="0 3.14159265358979"/>
            <inertial pos="0 0 -0.14" mass="0.2" diaginertia="0.0013127167 0.0013127167 0.0000121"/>
            <geom type="capsule" fromto="0 0 0 0 0 -0.28" size="0.015"/>
            <geom name="rl_toe" class="toe" pos="0 0 -0.28"/>
            <site name="toe1" pos="0 0 -0.28" size="0.005"/>
          </body>
        </body>
      </body>
      <body name="fr_hip" pos="0.325 -0.1575 0">
        <joint name="fr_hip_roll" type="hinge" axis="1 0 0" range="-0.43 0.43"/>
        <inertial pos="0 0 0" mass="2.75" diaginertia="0.00891458 0.0100573 0.01533698"/>
        <geom type="box" size="0.0975 0.085 0.05"/>
        <body name="fr_upper" pos="-0.0975 0 0">
          <joint name="fr_hip_pitch" type="hinge" axis="0 1 0" range="-3.14159265358979 3.14159265358979"/>
          <inertial pos="0 0 -0.125" mass="0.625" diaginertia="0.0040625 0.0040625 0.0003125"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.25" size="0.03"/>
          <body name="fr_lower" pos="0 0 -0.25">
            <joint name="fr_knee" type="hinge" axis="0 1 0" range="0 3.14159265358979"/>
            <inertial pos="0 0 -0.14" mass="0.2" diaginertia="0.0013127167 0.0013127167 0.0000121"/>
            <geom type="capsule" fromto="0 0 0 0 0 -0.28" size="0.015"/>
            <geom name="fr_toe" class="toe" pos="0 0 -0.28"/>
            <site name="toe2" pos="0 0 -0.28" size="0.005"/>
          </body>
        </body>
      </body>
      <body name="rr_hip" pos="-0.325 -0.1575 0">
        <joint name="rr_hip_roll" type="hinge" axis="1 0 0" range="-0.43 0.43"/>
        <inertial pos="0 0 0" mass="2.75" diaginertia="0.00891458 0.0100573 0.01533698"/>
        <geom type="box" size="0.0975 0.085 0.05"/>
        <body name="rr_upper" pos="-0.0975 0 0">
          <joint name="rr_hip_pitch" type="hinge" axis="0 1 0" range="-3.14159265358979 3.14159265358979"/>
          <inertial pos="0 0 -0.125" mass="0.625" diaginertia="0.0040625 0.0040625 0.0003125"/>
          <geom type="capsule" fromto="0 0 0 0 0 -0.25" size="0.03"/>
          <body name="rr_lower" pos="0 0 -0.25">
            <joint name="rr_knee" type="hinge" axis="0 1 0" range="0 3.14159265358979"/>
            <inertial pos="0 0 -0.14" mass="0.2" diaginertia="0.0013127167 0.0013127167 0.0000121"/>
            <geom type="capsule" fromto="0 0 0 0 0 -0.28" size="0.015"/>
            <geom name="rr_toe" class="toe" pos="0 0 -0.28"/>
            <site name="toe3" pos="0 0 -0.28" size="0.005"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="fl_hip_roll" joint="fl_hip_roll"/>
    <motor name="fl_hip_pitch" joint="fl_hip_pitch"/>
    <motor name="fl_knee" joint="fl_knee"/>
    <motor name="rl_hip_roll" joint="rl_hip_roll"/>
    <motor name="rl_hip_pitch" joint="rl_hip_pitch"/>
    <motor name="rl_knee" joint="rl_knee"/>
    <motor name="fr_hip_roll" joint="fr_hip_roll"/>
    <motor name="fr_hip_pitch" joint="fr_hip_pitch"/>
    <motor name="fr_knee" joint="fr_knee"/>
    <motor name="rr_hip_roll" joint="rr_hip_roll"/>
    <motor name="rr_hip_pitch" joint="rr_hip_pitch"/>
    <motor name="rr_knee" joint="rr_knee"/>
  </actuator>
</mujoco>
