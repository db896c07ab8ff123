<!-- RecapReach-v0: a 7-DoF arm (shoulder yaw/pitch/roll, elbow, forearm roll, wrist pitch/roll) on a table.
     Written for sb3_recap. Position servos with gravity compensation routed through the actuators, so that
     gravity is on and the motors (not a passive force) hold the arm up. -->
<mujoco model="recap_reach_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" gravity="0 0 -9.81"/>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <default>
    <joint type="hinge" armature="0.05" damping="8" actuatorgravcomp="true"/>
    <!-- arm links collide with the table only (contype 2 & table conaffinity 2), never with each other -->
    <geom type="capsule" size="0.035" density="800" contype="2" conaffinity="1" rgba="0.82 0.84 0.88 1"/>
    <position kp="250" forcerange="-80 80"/>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.28 0.32" rgb2="0.3 0.33 0.37" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="6 6"/>
    <material name="wood" rgba="0.55 0.42 0.3 1"/>
  </asset>

  <worldbody>
    <light pos="0.4 -0.6 1.6" dir="-0.2 0.4 -1"/>
    <camera name="overview" pos="1.5 -1.2 1.1" xyaxes="0.62 0.78 0 -0.33 0.26 0.91"/>
    <geom name="floor" type="plane" size="2 2 0.1" pos="0 0 -0.75" material="grid" contype="0" conaffinity="0"/>
    <!-- the table top is at z = 0 -->
    <geom name="table" type="box" size="0.9 0.9 0.02" pos="0.3 0 -0.02" material="wood" contype="1" conaffinity="2"/>

    <body name="base" pos="0 0 0">
      <geom name="base" type="cylinder" size="0.08 0.05" pos="0 0 0.05" contype="0" conaffinity="0" rgba="0.2 0.22 0.25 1"/>
      <body name="link1" pos="0 0 0.1" gravcomp="1">
        <joint name="shoulder_yaw" axis="0 0 1" range="-2.6 2.6" damping="10"/>
        <geom name="link1" fromto="0 0 0 0 0 0.05" size="0.05" contype="0" conaffinity="0"/>
        <body name="link2" pos="0 0 0.05" gravcomp="1">
          <joint name="shoulder_pitch" axis="0 1 0" range="-1.7 1.7" damping="18"/>
          <geom name="upper_arm" fromto="0 0 0 0 0 0.15" size="0.04"/>
          <body name="link3" pos="0 0 0.15" gravcomp="1">
            <joint name="upper_arm_roll" axis="0 0 1" range="-2.6 2.6" damping="6"/>
            <geom name="upper_arm_roll" fromto="0 0 0 0 0 0.15" size="0.037"/>
            <body name="link4" pos="0 0 0.15" gravcomp="1">
              <joint name="elbow" axis="0 1 0" range="-2.4 2.4" damping="10"/>
              <geom name="forearm" fromto="0 0 0 0 0 0.15" size="0.033"/>
              <body name="link5" pos="0 0 0.15" gravcomp="1">
                <joint name="forearm_roll" axis="0 0 1" range="-2.6 2.6" damping="4"/>
                <geom name="forearm_roll" fromto="0 0 0 0 0 0.15" size="0.03"/>
                <body name="link6" pos="0 0 0.15" gravcomp="1">
                  <joint name="wrist_pitch" axis="0 1 0" range="-1.9 1.9" damping="3"/>
                  <geom name="wrist" fromto="0 0 0 0 0 0.06" size="0.027"/>
                  <body name="hand" pos="0 0 0.06" gravcomp="1">
                    <joint name="wrist_roll" axis="0 0 1" range="-2.9 2.9" damping="2"/>
                    <geom name="hand" type="box" size="0.03 0.045 0.035" pos="0 0 0.035" rgba="0.9 0.55 0.2 1"/>
                    <site name="end_effector" pos="0 0 0.08" size="0.015" rgba="1 0.3 0.2 1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- the target is a mocap body: it is drawn but takes no part in the dynamics -->
    <body name="target" mocap="true" pos="0.4 0 0.3">
      <geom name="target" type="sphere" size="0.025" contype="0" conaffinity="0" rgba="0.2 0.85 0.3 0.8"/>
      <geom name="success_zone" type="sphere" size="0.08" contype="0" conaffinity="0" rgba="0.2 0.85 0.3 0.12"/>
    </body>
  </worldbody>

  <actuator>
    <position name="shoulder_yaw" joint="shoulder_yaw" ctrlrange="-2.6 2.6"/>
    <position name="shoulder_pitch" joint="shoulder_pitch" ctrlrange="-1.7 1.7" kp="300" forcerange="-120 120"/>
    <position name="upper_arm_roll" joint="upper_arm_roll" ctrlrange="-2.6 2.6"/>
    <position name="elbow" joint="elbow" ctrlrange="-2.4 2.4"/>
    <position name="forearm_roll" joint="forearm_roll" ctrlrange="-2.6 2.6" kp="150"/>
    <position name="wrist_pitch" joint="wrist_pitch" ctrlrange="-1.9 1.9" kp="120"/>
    <position name="wrist_roll" joint="wrist_roll" ctrlrange="-2.9 2.9" kp="80"/>
  </actuator>
</mujoco>
