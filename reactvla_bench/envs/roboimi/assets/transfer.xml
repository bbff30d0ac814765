<mujoco model="roboimi_transfer">
  <!--
    Object Transfer (paper, Appendix "RoboIMI setup and tasks"): the right arm grasps and
    lifts the wooden red_box and hands it to the left gripper.
  -->
  <include file="dual_arm.xml"/>

  <worldbody>
    <!-- Block: 12 cm x 3.5 cm x 3.5 cm, long axis along x so each gripper can hold one end. -->
    <body name="red_box" pos="0.22 0 0.0175">
      <freejoint name="red_box"/>
      <geom name="red_box" class="object" type="box" size="0.06 0.0175 0.0175" rgba="0.8 0.15 0.1 1"/>
    </body>
  </worldbody>
  <keyframe>
    <!-- home: each tool centre point 0.4 m in front of its base and 0.25 m above the table,
         pointing down, grippers open (solved with kinematics.ArmKinematics). qpos order: left
         arm joints 1-7 and fingers, right arm likewise, then the objects' free joints. -->
    <key name="home"
         qpos="0 0.148 0 2.18 0 0.814 0 0.04 0.04  0 0.148 0 2.18 0 0.814 0 0.04 0.04  0.22 0 0.0175 1 0 0 0"
         ctrl="0 0.148 0 2.18 0 0.814 0 1  0 0.148 0 2.18 0 0.814 0 1"/>
  </keyframe>
</mujoco>
