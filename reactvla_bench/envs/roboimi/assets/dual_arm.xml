<mujoco model="roboimi_dual_arm">
  <!--
    The RoboIMI platform: two 7-DoF arms facing each other across a table, each with a
    parallel-jaw gripper. The table top is the plane z = 0; the left arm stands at x = -0.7,
    the right arm at x = +0.7, both facing the centre. Task files include this scene and add
    their objects.
  -->
  <include file="arm_defaults.xml"/>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.32 0.30 0.28" rgb2="0.36 0.34 0.31"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <material name="table" rgba="0.62 0.52 0.40 1"/>
  </asset>

  <worldbody>
    <!-- Key light: directional, shadow casting only when render_quality="high". -->
    <light name="key" pos="0.3 -0.6 2.0" dir="-0.15 0.3 -1" directional="true"
           diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1" castshadow="true"/>
    <geom name="floor" type="plane" size="3 3 0.05" pos="0 0 -0.75" material="floor"
          contype="1" conaffinity="3"/>
    <!-- Table: 1.7 m x 1.0 m, top surface at z = 0. -->
    <body name="table">
      <geom name="table" type="box" size="0.85 0.5 0.02" pos="0 0 -0.02" material="table"
            contype="1" conaffinity="3" friction="0.8 0.01 0.0001"/>
      <geom type="box" size="0.03 0.03 0.365" pos="0.8 0.45 -0.405" material="table" contype="0" conaffinity="0"/>
      <geom type="box" size="0.03 0.03 0.365" pos="-0.8 0.45 -0.405" material="table" contype="0" conaffinity="0"/>
      <geom type="box" size="0.03 0.03 0.365" pos="0.8 -0.45 -0.405" material="table" contype="0" conaffinity="0"/>
      <geom type="box" size="0.03 0.03 0.365" pos="-0.8 -0.45 -0.405" material="table" contype="0" conaffinity="0"/>
    </body>

    <!-- Cameras. top: the global third-person view the policies see. angle and front:
         presentation views for videos. -->
    <camera name="top" pos="0 -0.7 1.2" xyaxes="1 0 0 0 1 0.6" fovy="50"/>
    <camera name="angle" pos="0.9 -1.1 0.9" xyaxes="0.77 0.64 0 -0.3 0.36 0.88" fovy="50"/>
    <camera name="front" pos="0 -1.5 0.45" xyaxes="1 0 0 0 0.25 1" fovy="45"/>

    <!-- Left arm: Diana-7-like serial chain (shoulder 0.2856 m above the base, 0.4586 m upper arm,
         0.4574 m forearm, 0.1 m wrist to flange; Agile Robots Diana 7 data sheet proportions),
         yaw-pitch-roll shoulder, pitch elbow, roll-pitch-roll wrist. -->
    <body name="left/base" pos="-0.7 0 0" quat="1 0 0 0" childclass="arm">
      <geom class="visual" type="cylinder" size="0.08 0.05" pos="0 0 0.05" rgba="0.25 0.25 0.28 1"/>
      <geom class="collision" type="cylinder" size="0.08 0.05" pos="0 0 0.05"/>
      <body name="left/link1" pos="0 0 0.1" gravcomp="1">
        <joint name="left/joint1" class="shoulder" axis="0 0 1" range="-3.05 3.05"/>
        <geom class="visual" type="capsule" fromto="0 0 0 0 0 0.14" size="0.06"/>
        <geom class="collision" type="capsule" fromto="0 0 0 0 0 0.14" size="0.06"/>
        <body name="left/link2" pos="0 0 0.1856" gravcomp="1">
          <joint name="left/joint2" class="shoulder" axis="0 1 0" range="-1.9 1.9"/>
          <geom class="joint_ring" type="cylinder" fromto="0 -0.065 0 0 0.065 0" size="0.06"/>
          <geom class="collision" type="sphere" size="0.06"/>
          <body name="left/link3" gravcomp="1">
            <joint name="left/joint3" class="shoulder" axis="0 0 1" range="-3.05 3.05"/>
            <geom class="visual" type="capsule" fromto="0 0 0.07 0 0 0.39" size="0.05"/>
            <geom class="collision" type="capsule" fromto="0 0 0.07 0 0 0.39" size="0.05"/>
            <body name="left/link4" pos="0 0 0.4586" gravcomp="1">
              <joint name="left/joint4" class="elbow" axis="0 1 0" range="-3.05 3.05"/>
              <geom class="joint_ring" type="cylinder" fromto="0 -0.055 0 0 0.055 0" size="0.05"/>
              <geom class="collision" type="sphere" size="0.05"/>
              <body name="left/link5" gravcomp="1">
                <joint name="left/joint5" class="wrist" axis="0 0 1" range="-3.05 3.05"/>
                <geom class="visual" type="capsule" fromto="0 0 0.06 0 0 0.40" size="0.04"/>
                <geom class="collision" type="capsule" fromto="0 0 0.06 0 0 0.40" size="0.04"/>
                <body name="left/link6" pos="0 0 0.4574" gravcomp="1">
                  <joint name="left/joint6" class="wrist" axis="0 1 0" range="-3.05 3.05"/>
                  <geom class="joint_ring" type="cylinder" fromto="0 -0.045 0 0 0.045 0" size="0.04"/>
                  <geom class="collision" type="sphere" size="0.04"/>
                  <body name="left/link7" gravcomp="1">
                    <joint name="left/joint7" class="wrist" axis="0 0 1" range="-3.05 3.05"/>
                    <geom class="visual" type="cylinder" fromto="0 0 0.03 0 0 0.1" size="0.035"/>
                    <geom class="collision" type="cylinder" fromto="0 0 0.03 0 0 0.1" size="0.035"/>
                    <!-- Parallel-jaw gripper. Its z axis is the approach direction; the fingers
                         close along its y axis. -->
                    <body name="left/gripper" pos="0 0 0.1" gravcomp="1">
                      <geom class="visual" type="box" size="0.02 0.055 0.02" pos="0 0 0.02"
                            rgba="0.25 0.25 0.28 1"/>
                      <geom name="left/palm" class="collision" type="box" size="0.02 0.055 0.02"
                            pos="0 0 0.02"/>
                      <!-- Tool centre point: between the pads, 7.5 cm from the flange. -->
                      <site name="left/tcp" pos="0 0 0.075" size="0.004" rgba="1 0 0 0" group="4"/>
                      <camera name="left_wrist" pos="0.045 0 0.045" xyaxes="0 -1 0 -1 0 -0.35"
                              fovy="75"/>
                      <body name="left/finger_a" pos="0 0 0.04" gravcomp="1">
                        <joint name="left/finger_a" class="finger" axis="0 1 0"/>
                        <geom class="visual" type="box" size="0.01 0.004 0.03" pos="0 0.007 0.03"/>
                        <geom name="left/finger_a" class="collision" type="box" size="0.01 0.004 0.03"
                              pos="0 0.007 0.03"/>
                        <geom name="left/finger_a_pad" class="pad" type="box" size="0.009 0.0015 0.02"
                              pos="0 0.0015 0.035"/>
                      </body>
                      <body name="left/finger_b" pos="0 0 0.04" gravcomp="1">
                        <joint name="left/finger_b" class="finger" axis="0 -1 0"/>
                        <geom class="visual" type="box" size="0.01 0.004 0.03" pos="0 -0.007 0.03"/>
                        <geom name="left/finger_b" class="collision" type="box" size="0.01 0.004 0.03"
                              pos="0 -0.007 0.03"/>
                        <geom name="left/finger_b_pad" class="pad" type="box" size="0.009 0.0015 0.02"
                              pos="0 -0.0015 0.035"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- Right arm: Diana-7-like serial chain (shoulder 0.2856 m above the base, 0.4586 m upper arm,
         0.4574 m forearm, 0.1 m wrist to flange; Agile Robots Diana 7 data sheet proportions),
         yaw-pitch-roll shoulder, pitch elbow, roll-pitch-roll wrist. -->
    <body name="right/base" pos="0.7 0 0" quat="0 0 0 1" childclass="arm">
      <geom class="visual" type="cylinder" size="0.08 0.05" pos="0 0 0.05" rgba="0.25 0.25 0.28 1"/>
      <geom class="collision" type="cylinder" size="0.08 0.05" pos="0 0 0.05"/>
      <body name="right/link1" pos="0 0 0.1" gravcomp="1">
        <joint name="right/joint1" class="shoulder" axis="0 0 1" range="-3.05 3.05"/>
        <geom class="visual" type="capsule" fromto="0 0 0 0 0 0.14" size="0.06"/>
        <geom class="collision" type="capsule" fromto="0 0 0 0 0 0.14" size="0.06"/>
        <body name="right/link2" pos="0 0 0.1856" gravcomp="1">
          <joint name="right/joint2" class="shoulder" axis="0 1 0" range="-1.9 1.9"/>
          <geom class="joint_ring" type="cylinder" fromto="0 -0.065 0 0 0.065 0" size="0.06"/>
          <geom class="collision" type="sphere" size="0.06"/>
          <body name="right/link3" gravcomp="1">
            <joint name="right/joint3" class="shoulder" axis="0 0 1" range="-3.05 3.05"/>
            <geom class="visual" type="capsule" fromto="0 0 0.07 0 0 0.39" size="0.05"/>
            <geom class="collision" type="capsule" fromto="0 0 0.07 0 0 0.39" size="0.05"/>
            <body name="right/link4" pos="0 0 0.4586" gravcomp="1">
              <joint name="right/joint4" class="elbow" axis="0 1 0" range="-3.05 3.05"/>
              <geom class="joint_ring" type="cylinder" fromto="0 -0.055 0 0 0.055 0" size="0.05"/>
              <geom class="collision" type="sphere" size="0.05"/>
              <body name="right/link5" gravcomp="1">
                <joint name="right/joint5" class="wrist" axis="0 0 1" range="-3.05 3.05"/>
                <geom class="visual" type="capsule" fromto="0 0 0.06 0 0 0.40" size="0.04"/>
                <geom class="collision" type="capsule" fromto="0 0 0.06 0 0 0.40" size="0.04"/>
                <body name="right/link6" pos="0 0 0.4574" gravcomp="1">
                  <joint name="right/joint6" class="wrist" axis="0 1 0" range="-3.05 3.05"/>
                  <geom class="joint_ring" type="cylinder" fromto="0 -0.045 0 0 0.045 0" size="0.04"/>
                  <geom class="collision" type="sphere" size="0.04"/>
                  <body name="right/link7" gravcomp="1">
                    <joint name="right/joint7" class="wrist" axis="0 0 1" range="-3.05 3.05"/>
                    <geom class="visual" type="cylinder" fromto="0 0 0.03 0 0 0.1" size="0.035"/>
                    <geom class="collision" type="cylinder" fromto="0 0 0.03 0 0 0.1" size="0.035"/>
                    <!-- Parallel-jaw gripper. Its z axis is the approach direction; the fingers
                         close along its y axis. -->
                    <body name="right/gripper" pos="0 0 0.1" gravcomp="1">
                      <geom class="visual" type="box" size="0.02 0.055 0.02" pos="0 0 0.02"
                            rgba="0.25 0.25 0.28 1"/>
                      <geom name="right/palm" class="collision" type="box" size="0.02 0.055 0.02"
                            pos="0 0 0.02"/>
                      <!-- Tool centre point: between the pads, 7.5 cm from the flange. -->
                      <site name="right/tcp" pos="0 0 0.075" size="0.004" rgba="1 0 0 0" group="4"/>
                      <camera name="right_wrist" pos="0.045 0 0.045" xyaxes="0 -1 0 -1 0 -0.35"
                              fovy="75"/>
                      <body name="right/finger_a" pos="0 0 0.04" gravcomp="1">
                        <joint name="right/finger_a" class="finger" axis="0 1 0"/>
                        <geom class="visual" type="box" size="0.01 0.004 0.03" pos="0 0.007 0.03"/>
                        <geom name="right/finger_a" class="collision" type="box" size="0.01 0.004 0.03"
                              pos="0 0.007 0.03"/>
                        <geom name="right/finger_a_pad" class="pad" type="box" size="0.009 0.0015 0.02"
                              pos="0 0.0015 0.035"/>
                      </body>
                      <body name="right/finger_b" pos="0 0 0.04" gravcomp="1">
                        <joint name="right/finger_b" class="finger" axis="0 -1 0"/>
                        <geom class="visual" type="box" size="0.01 0.004 0.03" pos="0 -0.007 0.03"/>
                        <geom name="right/finger_b" class="collision" type="box" size="0.01 0.004 0.03"
                              pos="0 -0.007 0.03"/>
                        <geom name="right/finger_b_pad" class="pad" type="box" size="0.009 0.0015 0.02"
                              pos="0 -0.0015 0.035"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- Each gripper's opening: the sum of both finger travels, scaled so 8 cm reads as 1. -->
    <fixed name="left/gripper">
      <joint joint="left/finger_a" coef="12.5"/>
      <joint joint="left/finger_b" coef="12.5"/>
    </fixed>
    <fixed name="right/gripper">
      <joint joint="right/finger_a" coef="12.5"/>
      <joint joint="right/finger_b" coef="12.5"/>
    </fixed>
  </tendon>

  <equality>
    <!-- The two fingers of a gripper move symmetrically. -->
    <joint joint1="left/finger_a" joint2="left/finger_b" solref="0.005 1"/>
    <joint joint1="right/finger_a" joint2="right/finger_b" solref="0.005 1"/>
  </equality>

  <actuator>
    <!-- Position servos, named like their joints; left arm first (the action layout). -->
    <position name="left/joint1" class="shoulder" joint="left/joint1" ctrlrange="-3.05 3.05"/>
    <position name="left/joint2" class="shoulder" joint="left/joint2" ctrlrange="-1.9 1.9"/>
    <position name="left/joint3" class="shoulder" joint="left/joint3" ctrlrange="-3.05 3.05"/>
    <position name="left/joint4" class="elbow" joint="left/joint4" ctrlrange="-3.05 3.05"/>
    <position name="left/joint5" class="wrist" joint="left/joint5" ctrlrange="-3.05 3.05"/>
    <position name="left/joint6" class="wrist" joint="left/joint6" ctrlrange="-3.05 3.05"/>
    <position name="left/joint7" class="wrist" joint="left/joint7" ctrlrange="-3.05 3.05"/>
    <!-- Gripper opening: 0 closed, 1 fully open (tendon length = 12.5 x total finger travel).
         kp 20 per unit opening saturates at 2.4, i.e. 30 N on each finger. -->
    <position name="left/gripper" class="arm" tendon="left/gripper" ctrlrange="0 1" kp="20" kv="0"
              forcerange="-2.4 2.4"/>
    <position name="right/joint1" class="shoulder" joint="right/joint1" ctrlrange="-3.05 3.05"/>
    <position name="right/joint2" class="shoulder" joint="right/joint2" ctrlrange="-1.9 1.9"/>
    <position name="right/joint3" class="shoulder" joint="right/joint3" ctrlrange="-3.05 3.05"/>
    <position name="right/joint4" class="elbow" joint="right/joint4" ctrlrange="-3.05 3.05"/>
    <position name="right/joint5" class="wrist" joint="right/joint5" ctrlrange="-3.05 3.05"/>
    <position name="right/joint6" class="wrist" joint="right/joint6" ctrlrange="-3.05 3.05"/>
    <position name="right/joint7" class="wrist" joint="right/joint7" ctrlrange="-3.05 3.05"/>
    <!-- Gripper opening: 0 closed, 1 fully open (tendon length = 12.5 x total finger travel).
         kp 20 per unit opening saturates at 2.4, i.e. 30 N on each finger. -->
    <position name="right/gripper" class="arm" tendon="right/gripper" ctrlrange="0 1" kp="20" kv="0"
              forcerange="-2.4 2.4"/>
  </actuator>
</mujoco>
