<!--
  One ANYmal-like quadruped (paper Table II), described once.  quadteam/scene.py
  attaches N copies of it under the payload with mujoco.MjSpec; nothing here
  is copied elsewhere.

  Table II: mass 30 kg, body 0.53 m x 0.27 m, thigh and shank 0.25 m.
  Masses: trunk 19.2 kg + 4 legs x (hip 1.0 + thigh 1.4 + shank 0.25 + foot 0.05)
  = 30.0 kg.  The support on the back (the paper's 1.96 kg cylinder, r 0.2 m,
  h 0.1 m) is a separate body "support": see its comment.

  Legs: HAA (abduction, about x), HFE (hip flexion, about y), KFE (knee, about
  y), knees pointing inward as on ANYmal: front KFE bends negative, hind KFE
  positive.  Standing pose HFE +-0.4, KFE -+0.8 puts the trunk 0.49 m above
  the ground (2 x 0.25 cos 0.4 + foot radius 0.03): Table II's 0.5 m height.

  Actuators are the paper's PD controller: MuJoCo position actuators with
  kp 80 N m/rad and kv 2 N m s/rad (ANYmal's joint PD gains in legged_gym),
  torque limited to +-80 N m (ANYmal's drive limit).

  Collision classes (contype / conaffinity bits):
    bit 1 (value 1): terrain.  The heightfield has contype 1, conaffinity 0.
    bit 2 (value 2): payload.  The payload has contype 2, conaffinity 0.
  Feet collide with terrain only (conaffinity 1), the trunk with terrain and
  payload (conaffinity 3), the support with the payload only (conaffinity 2).
  Nothing else collides: no leg links, no robot-robot contact (the robots
  stand metres apart under the payload's vertices).
-->
<mujoco model="anymal_like">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="robot">
      <joint damping="0.1" armature="0.02"/>
      <!-- Group 1: robots are drawn but kept out of group 0, the terrain's. -->
      <geom contype="0" conaffinity="0" friction="0.7 0.005 0.0001" condim="3" group="1"/>
      <position kp="80" kv="2" forcerange="-80 80"/>
      <default class="haa">
        <joint axis="1 0 0" range="-0.72 0.72"/>
        <position ctrlrange="-0.72 0.72"/>
      </default>
      <default class="hfe">
        <joint axis="0 1 0" range="-1.6 1.6"/>
        <position ctrlrange="-1.6 1.6"/>
      </default>
      <default class="kfe_front">
        <joint axis="0 1 0" range="-2.6 0.1"/>
        <position ctrlrange="-2.6 0.1"/>
      </default>
      <default class="kfe_hind">
        <joint axis="0 1 0" range="-0.1 2.6"/>
        <position ctrlrange="-0.1 2.6"/>
      </default>
      <default class="foot">
        <!-- Restitution 0.2 against terrain: the solref is set by scene.py. -->
        <geom type="sphere" size="0.03" mass="0.05" conaffinity="1" rgba="0.1 0.1 0.1 1"/>
      </default>
      <default class="thigh">
        <geom type="capsule" size="0.04" fromto="0 0 0 0 0 -0.25" mass="1.4" rgba="0.8 0.3 0.1 1"/>
      </default>
      <default class="shank">
        <geom type="capsule" size="0.025" fromto="0 0 0 0 0 -0.25" mass="0.25" rgba="0.3 0.3 0.3 1"/>
      </default>
      <default class="hip">
        <geom type="capsule" size="0.05" fromto="-0.04 0 0 0.04 0 0" mass="1.0" rgba="0.3 0.3 0.3 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="trunk" pos="0 0 0.49" childclass="robot">
      <freejoint name="root"/>
      <!-- Explicit inertia of a 0.53 x 0.27 x 0.2 m box of 19.2 kg. -->
      <inertial pos="0 0 0" mass="19.2" diaginertia="0.1806 0.5134 0.5660"/>
      <geom name="trunk_visual" type="box" size="0.265 0.135 0.1" mass="0" rgba="0.9 0.6 0.1 1" group="2"/>
      <!-- Collision stand-in for the trunk: a capsule spanning the body's 0.53 m
           length and 0.27 m width.  Capsule-heightfield and capsule-box are
           cheap in MJX; box-box and box-heightfield are not. -->
      <geom name="trunk_collision" type="capsule" size="0.135" fromto="-0.13 0 0 0.13 0 0" mass="0" conaffinity="3" group="3"/>
      <site name="imu" pos="0 0 0"/>

      <!-- The paper's support is a 1.96 kg cylinder (r 0.2 m, h 0.1 m) on the
           back.  MJX has no cylinder-box collision (put_model raises
           NotImplementedError), so the support here is two horizontal capsules
           crossed at right angles, r 0.05 m and 0.4 m end to end: the same
           footprint (0.4 m across), the same height (0.1 m) and mass
           (2 x 0.98 kg), and a flat top: both capsules' upper lines lie in the
           plane 0.1 m above the back, so a payload resting on it touches four
           points spread over the 0.4 m disk, as on a cylinder's top face. -->
      <body name="support" pos="0 0 0.1">
        <geom name="support_x" type="capsule" size="0.05" fromto="-0.15 0 0.05 0.15 0 0.05" mass="0.98" conaffinity="2" rgba="0.6 0.6 0.6 1"/>
        <geom name="support_y" type="capsule" size="0.05" fromto="0 -0.15 0.05 0 0.15 0.05" mass="0.98" conaffinity="2" rgba="0.6 0.6 0.6 1"/>
        <site name="support_top" pos="0 0 0.1"/>
      </body>

      <body name="LF_hip" pos="0.265 0.135 0">
        <joint name="LF_HAA" class="haa"/>
        <geom class="hip"/>
        <body name="LF_thigh" pos="0 0.06 0">
          <joint name="LF_HFE" class="hfe"/>
          <geom class="thigh"/>
          <body name="LF_shank" pos="0 0 -0.25">
            <joint name="LF_KFE" class="kfe_front"/>
            <geom class="shank"/>
            <geom name="LF_foot" class="foot" pos="0 0 -0.25"/>
            <site name="LF_foot" pos="0 0 -0.25"/>
          </body>
        </body>
      </body>
      <body name="RF_hip" pos="0.265 -0.135 0">
        <joint name="RF_HAA" class="haa"/>
        <geom class="hip"/>
        <body name="RF_thigh" pos="0 -0.06 0">
          <joint name="RF_HFE" class="hfe"/>
          <geom class="thigh"/>
          <body name="RF_shank" pos="0 0 -0.25">
            <joint name="RF_KFE" class="kfe_front"/>
            <geom class="shank"/>
            <geom name="RF_foot" class="foot" pos="0 0 -0.25"/>
            <site name="RF_foot" pos="0 0 -0.25"/>
          </body>
        </body>
      </body>
      <body name="LH_hip" pos="-0.265 0.135 0">
        <joint name="LH_HAA" class="haa"/>
        <geom class="hip"/>
        <body name="LH_thigh" pos="0 0.06 0">
          <joint name="LH_HFE" class="hfe"/>
          <geom class="thigh"/>
          <body name="LH_shank" pos="0 0 -0.25">
            <joint name="LH_KFE" class="kfe_hind"/>
            <geom class="shank"/>
            <geom name="LH_foot" class="foot" pos="0 0 -0.25"/>
            <site name="LH_foot" pos="0 0 -0.25"/>
          </body>
        </body>
      </body>
      <body name="RH_hip" pos="-0.265 -0.135 0">
        <joint name="RH_HAA" class="haa"/>
        <geom class="hip"/>
        <body name="RH_thigh" pos="0 -0.06 0">
          <joint name="RH_HFE" class="hfe"/>
          <geom class="thigh"/>
          <body name="RH_shank" pos="0 0 -0.25">
            <joint name="RH_KFE" class="kfe_hind"/>
            <geom class="shank"/>
            <geom name="RH_foot" class="foot" pos="0 0 -0.25"/>
            <site name="RH_foot" pos="0 0 -0.25"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="LF_HAA" joint="LF_HAA" class="haa"/>
    <position name="LF_HFE" joint="LF_HFE" class="hfe"/>
    <position name="LF_KFE" joint="LF_KFE" class="kfe_front"/>
    <position name="RF_HAA" joint="RF_HAA" class="haa"/>
    <position name="RF_HFE" joint="RF_HFE" class="hfe"/>
    <position name="RF_KFE" joint="RF_KFE" class="kfe_front"/>
    <position name="LH_HAA" joint="LH_HAA" class="haa"/>
    <position name="LH_HFE" joint="LH_HFE" class="hfe"/>
    <position name="LH_KFE" joint="LH_KFE" class="kfe_hind"/>
    <position name="RH_HAA" joint="RH_HAA" class="haa"/>
    <position name="RH_HFE" joint="RH_HFE" class="hfe"/>
    <position name="RH_KFE" joint="RH_KFE" class="kfe_hind"/>
  </actuator>

  <sensor>
    <framelinvel name="LF_foot_vel" objtype="site" objname="LF_foot"/>
    <framelinvel name="RF_foot_vel" objtype="site" objname="RF_foot"/>
    <framelinvel name="LH_foot_vel" objtype="site" objname="LH_foot"/>
    <framelinvel name="RH_foot_vel" objtype="site" objname="RH_foot"/>
    <!-- What the environment reads besides qpos/qvel, the same under MJX and
         MuJoCo C (quadteam/physics.py): foot positions, actuator forces. -->
    <framepos name="LF_foot_pos" objtype="site" objname="LF_foot"/>
    <framepos name="RF_foot_pos" objtype="site" objname="RF_foot"/>
    <framepos name="LH_foot_pos" objtype="site" objname="LH_foot"/>
    <framepos name="RH_foot_pos" objtype="site" objname="RH_foot"/>
    <actuatorfrc name="LF_HAA_frc" actuator="LF_HAA"/>
    <actuatorfrc name="LF_HFE_frc" actuator="LF_HFE"/>
    <actuatorfrc name="LF_KFE_frc" actuator="LF_KFE"/>
    <actuatorfrc name="RF_HAA_frc" actuator="RF_HAA"/>
    <actuatorfrc name="RF_HFE_frc" actuator="RF_HFE"/>
    <actuatorfrc name="RF_KFE_frc" actuator="RF_KFE"/>
    <actuatorfrc name="LH_HAA_frc" actuator="LH_HAA"/>
    <actuatorfrc name="LH_HFE_frc" actuator="LH_HFE"/>
    <actuatorfrc name="LH_KFE_frc" actuator="LH_KFE"/>
    <actuatorfrc name="RH_HAA_frc" actuator="RH_HAA"/>
    <actuatorfrc name="RH_HFE_frc" actuator="RH_HFE"/>
    <actuatorfrc name="RH_KFE_frc" actuator="RH_KFE"/>
  </sensor>
</mujoco>
