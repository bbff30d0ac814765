<mujoco model="roboimi_peg_socket_v1">
  <!--
    Peg-in-Socket (paper, Appendix "RoboIMI setup and tasks"): the right arm picks the wooden
    red_peg, the left arm picks the blue_socket and holds it in the air, and the peg is
    inserted until it touches the pin inside the socket. Both objects lie with their long
    axis along x; the socket opens towards +x (towards the right arm).
  -->
  <include file="dual_arm.xml"/>

  <worldbody>
    <!-- Peg: 14 cm x 2.2 cm x 2.2 cm. Initial pose is drawn by the task at reset. -->
    <body name="red_peg" pos="0.22 0 0.011">
      <freejoint name="red_peg"/>
      <geom name="red_peg" class="object" type="box" size="0.07 0.011 0.011" rgba="0.8 0.15 0.1 1"/>
    </body>
    <!-- Socket (v1): 12 cm x 5 cm x 5 cm, a 2.8 cm x 2.8 cm bore 9 cm deep open at +x, a
         3 cm closed end, and a 2 cm pin standing on the closed end inside the bore.
         Radial clearance for the peg: (2.8 - 2.2) / 2 = 3 mm, the clearance of ManiSkill's
         PegInsertionSide-v1 (haosulab/ManiSkill, mani_skill/envs/tasks/tabletop/
         peg_insertion_side.py, _clearance = 0.003), a square peg in a hole of four box
         walls as here. v0 had 5 mm. Walls 1.1 cm thick (v0: 9 mm). -->
    <body name="blue_socket" pos="-0.22 0 0.025">
      <freejoint name="blue_socket"/>
      <geom name="socket_end" class="object" type="box" size="0.015 0.025 0.025" pos="-0.045 0 0"
            rgba="0.1 0.25 0.8 1"/>
      <geom name="socket_bottom" class="object" type="box" size="0.045 0.025 0.0055"
            pos="0.015 0 -0.0195" rgba="0.1 0.25 0.8 1"/>
      <geom name="socket_top" class="object" type="box" size="0.045 0.025 0.0055"
            pos="0.015 0 0.0195" rgba="0.1 0.25 0.8 1"/>
      <geom name="socket_side_a" class="object" type="box" size="0.045 0.0055 0.014"
            pos="0.015 0.0195 0" rgba="0.1 0.25 0.8 1"/>
      <geom name="socket_side_b" class="object" type="box" size="0.045 0.0055 0.014"
            pos="0.015 -0.0195 0" rgba="0.1 0.25 0.8 1"/>
      <geom name="pin" class="object" type="box" size="0.01 0.005 0.005" pos="-0.02 0 0"
            rgba="0.95 0.8 0.1 1"/>
    </body>
  </worldbody>
  <keyframe>
    <!-- home: each tool centre point 0.4 m in front of its base and 0.25 m above the table,
         pointing down, grippers open (solved with kinematics.ArmKinematics). qpos order: left
         arm joints 1-7 and fingers, right arm likewise, then the objects' free joints. -->
    <key name="home"
         qpos="0 0.148 0 2.18 0 0.814 0 0.04 0.04  0 0.148 0 2.18 0 0.814 0 0.04 0.04  0.22 0 0.011 1 0 0 0  -0.22 0 0.025 1 0 0 0"
         ctrl="0 0.148 0 2.18 0 0.814 0 1  0 0.148 0 2.18 0 0.814 0 1"/>
  </keyframe>
</mujoco>
