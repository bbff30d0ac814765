<mujoco model="roboimi_arm_defaults">
  <!--
    Shared compiler settings, physics options and default classes of the RoboIMI dual-arm
    platform. Units: metres, kilograms, seconds, radians. Included by dual_arm.xml.
  -->
  <compiler angle="radian" autolimits="true"/>

  <!--
    2 ms physics step (the task issue: 50 Hz control over a 2 ms step, 10 substeps).
    implicitfast integrates the servo damping implicitly, which keeps stiff position actuators
    stable at this step. Elliptic cones with impratio 10 are MuJoCo's recommended setting for
    stable frictional grasps (MuJoCo documentation, "Modeling / contact").
  -->
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <visual>
    <!-- Offscreen buffer large enough for the 640x480 presentation frames; no MSAA, which
         costs much on a CPU rasteriser (llvmpipe). -->
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="2048" offsamples="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.05 0.05 0.05"/>
  </visual>

  <default>
    <!-- Arm joints and servos. Gains were tuned for critically damped tracking of smooth
         50 Hz targets with gravity compensated (gravcomp on every arm body); see
         tests/test_roboimi_physics.py for the step-response check. -->
    <default class="arm">
      <joint armature="0.1" damping="1" frictionloss="0.1"/>
      <geom solref="0.004 1"/>
      <default class="shoulder">
        <!-- kp in N m/rad, kv in N m s/rad; torque limits of a 7 kg-payload arm's base joints -->
        <joint armature="0.2"/>
        <position kp="2500" kv="150" forcerange="-200 200"/>
      </default>
      <default class="elbow">
        <position kp="1800" kv="100" forcerange="-120 120"/>
      </default>
      <default class="wrist">
        <joint armature="0.05" damping="0.5"/>
        <position kp="500" kv="20" forcerange="-40 40"/>
      </default>
      <default class="finger">
        <!-- Each finger slides 0 to 4 cm outwards from the closed position: 8 cm stroke. -->
        <joint type="slide" range="0 0.04" armature="0.01" damping="2" frictionloss="0"/>
      </default>
      <default class="visual">
        <geom group="2" contype="0" conaffinity="0" density="0" rgba="0.92 0.92 0.94 1"/>
        <default class="joint_ring">
          <geom rgba="0.15 0.15 0.17 1"/>
        </default>
      </default>
      <default class="collision">
        <!-- Arm geoms (bit 2) touch the table and objects (bit 1), not each other. -->
        <geom group="3" contype="2" conaffinity="1" density="800"/>
        <default class="pad">
          <!-- High-friction rubber finger pads; condim 4 adds torsional friction so a held
               object does not spin about the grasp axis. -->
          <geom condim="4" friction="1.5 0.02 0.0001" solref="0.002 1" priority="1"
                rgba="0.1 0.1 0.1 1"/>
        </default>
      </default>
    </default>

    <default class="object">
      <!-- Wood: about 600 kg/m^3; friction 1 against the table and the pads. -->
      <geom density="600" contype="1" conaffinity="3" condim="4" friction="1 0.01 0.0001"
            group="0"/>
    </default>
  </default>
</mujoco>
