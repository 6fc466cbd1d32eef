<!--
  Vision 60 on a flat floor, for simulation and rendering.  The floor plane sits at z = -0.02, one
  toe-sphere radius below the toe sites, so that a toe site at height 0 is a toe touching the floor
  and the contact-free kinematics of the gait NLP (toe height = site z) hold exactly in simulation.
-->
<mujoco model="vision60 scene">
  <include file="vision60.xml"/>
  <option timestep="0.0005" integrator="implicitfast" cone="pyramidal"/>
  <statistic center="0 0 0.2" extent="1.2"/>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="140" elevation="-20" offwidth="1280" offheight="720"/>
  </visual>
  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5" reflectance="0.2"/>
  </asset>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" pos="0 0 -0.02" size="0 0 0.05" material="groundplane" contype="1" conaffinity="1" condim="3" friction="0.6 0.005 0.0001"/>
  </worldbody>
</mujoco>
