<!--
  Vision 60 on a flat floor, for simulation and rendering.  The floor plane sits at z = -0.02, one
  toe-sphere radius below the toe sites, so that a toe site at height 0 is a toe touching the floor
  and the contact-free kinematics of the gait NLP (toe height = site z) hold exactly in simulation.

  Friction: elliptic cones (isotropic Coulomb friction, |f_t| <= mu f_n in every direction) with
  impratio 100 (friction constraints 100 times stiffer than the normal ones, so a stance toe holds
  instead of creeping), the convention of MuJoCo Menagerie's quadrupeds.  MuJoCo's pyramidal cone
  (its default) bounds |f_t1| + |f_t2| <= mu f_n in the contact frame: friction then depends on the
  direction of sliding (mu along the axes, mu / sqrt 2 at 45 degrees).  Under the PD law (22) the
  swing toes touch down a little early (the stance legs sag by about u / k_p) and skid ~2 cm before
  t = T; with pyramidal cones the four toes skidded unequally (14 to 32 mm a step for gait 3) and
  the bias rolled gait 3 over in 4 s, with elliptic cones they skid alike (18-19 mm) and every
  stepping gait holds its roll within 0.05 rad (docs/decisions.md#elliptic-cones).
-->
<mujoco model="vision60 scene">
  <include file="vision60.xml"/>
  <option timestep="0.0005" integrator="implicitfast" cone="elliptic" impratio="100"/>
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
