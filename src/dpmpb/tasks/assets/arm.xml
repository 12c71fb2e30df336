<!--
  Low-rigidity arm (dpmpb.tasks.arm): a 6-joint arm with a parallel gripper on a table, seen by a fixed camera.
  Units: m, kg, s, N, rad. The table top is z = 0, the arm's base stands at the origin, x points forward (away
  from the base, towards the camera), z up. In the zero pose every link points straight up.

  Joints: j1 base yaw (z), j2 shoulder, j3 elbow and j4 wrist pitch (all about y: positive leans the distal part
  forward, the way gravity pulls it when the arm reaches out), j5 wrist tilt (about x), j6 tool roll (about the
  tool axis). The gripper's two fingers slide along the palm's x axis, coupled (one actuator, an equality); they
  open 52 mm between their pads. The object, a box resized per episode, is added by dpmpb/tasks/arm.py (MjSpec).

  Every joint is a position servo of low stiffness (the actuators at the end): a plastic arm's servos and links
  give, so the arm sags under its own weight and under what it holds. The elbow is the softest (2.5 N m/rad): it is
  high above the gripper, so its sag moves the grasp point mostly over the table, towards the base, which a rigid
  model cannot know. The wrist and the gripper's servo (0.5 kg together) load it.
-->
<mujoco model="low_rigidity_arm">
  <compiler angle="radian" autolimits="true"/>

  <!-- 4 ms steps, 250 per 1 s control period. implicitfast integrates the joints' damping implicitly; the stiffest
       element, the gripper's servo (1000 N/m on 50 g of finger armature), rings at 140 rad/s, inside the stable
       range of a 4 ms step. Elliptic cones: the grip's friction is the same in every direction. -->
  <option timestep="0.004" integrator="implicitfast" cone="elliptic" gravity="0 0 -9.81"/>

  <visual>
    <!-- No shadow map: at 64x64 the default 4096 map costs 45-90 ms a frame on a CPU, without it 0.3 ms. -->
    <quality shadowsize="0"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
  </visual>

  <default>
    <geom contype="1" conaffinity="1" condim="3" friction="1.0 0.005 0.0001" solref="0.008 1"
          solimp="0.95 0.99 0.001"/>
    <default class="link">
      <!-- The arm's links never touch each other or the table: only the fingers and the object make contacts. -->
      <geom contype="0" conaffinity="0" rgba="0.15 0.25 0.55 1"/>
    </default>
    <!-- A finger is a slippery body (friction 0.2, with priority: it slides over the table and over the top of an
         object it lands on) with a grippy pad on its inner face (1.5). -->
    <default class="finger">
      <geom type="box" contype="2" conaffinity="1" condim="3" priority="2" friction="0.2 0.005 0.0001"
            rgba="0.1 0.1 0.1 1"/>
      <default class="pad">
        <geom condim="4" friction="1.5 0.01 0.0001" rgba="0.85 0.85 0.85 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light pos="0.3 0.0 1.2" dir="0 0 -1" directional="true" diffuse="0.4 0.4 0.4" castshadow="false"/>
    <!-- The table has priority over the object, so their friction is the table's 0.4: an object pushed by a finger
         slides rather than tips. (The fingers' own priority is higher still: they slide on the table at 0.2.) -->
    <geom name="table" type="box" pos="0.17 0 -0.02" size="0.33 0.34 0.02" priority="1"
          friction="0.4 0.005 0.0001" contype="1" conaffinity="2" rgba="0.6 0.62 0.6 1"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" contype="0" conaffinity="0"
          rgba="0.35 0.32 0.3 1"/>
    <camera name="camera" pos="0.45 0 0.5" xyaxes="0 1 0 -0.8235 0 0.5673" fovy="45"/>

    <geom name="base" class="link" type="cylinder" pos="0 0 0.05" size="0.05 0.05" rgba="0.3 0.3 0.32 1"/>
    <body name="link1" pos="0 0 0.10">
      <joint name="j1" axis="0 0 1" range="-2.6 2.6" damping="1.5" armature="0.01"/>
      <geom class="link" type="cylinder" pos="0 0 0.03" size="0.04 0.03" mass="0.4"/>
      <body name="link2" pos="0 0 0.06">
        <joint name="j2" axis="0 1 0" range="-1.5 1.9" damping="1.2" armature="0.01"/>
        <geom class="link" type="capsule" fromto="0 0 0 0 0 0.20" size="0.025" mass="0.35"/>
        <body name="link3" pos="0 0 0.20">
          <joint name="j3" axis="0 1 0" range="-0.5 2.6" damping="0.4" armature="0.005"/>
          <geom class="link" type="capsule" fromto="0 0 0 0 0 0.18" size="0.02" mass="0.30"/>
          <body name="link4" pos="0 0 0.18">
            <joint name="j4" axis="0 1 0" range="-1.0 2.6" damping="0.1" armature="0.002"/>
            <geom class="link" type="capsule" fromto="0 0 0 0 0 0.03" size="0.018" mass="0.2"/>
            <body name="link5" pos="0 0 0.03">
              <joint name="j5" axis="1 0 0" range="-1.2 1.2" damping="0.05" armature="0.002"/>
              <geom class="link" type="cylinder" pos="0 0 0.01" size="0.018 0.01" mass="0.05"/>
              <body name="link6" pos="0 0 0.02">
                <joint name="j6" axis="0 0 1" range="-2.6 2.6" damping="0.05" armature="0.002"/>
                <geom class="link" type="cylinder" pos="0 0 0.005" size="0.02 0.005" mass="0.02"/>
                <geom name="palm" class="link" type="box" pos="0 0 0.025" size="0.04 0.016 0.01" mass="0.25"
                      rgba="0.1 0.1 0.1 1"/>
                <!-- The grasp point: between the fingers, 15 mm above their tips (the tips are 95 mm out). -->
                <site name="grasp" pos="0 0 0.08" size="0.004"/>
                <body name="finger_l" pos="0.0305 0 0.065">
                  <joint name="finger_l" type="slide" axis="-1 0 0" range="0 0.026" damping="2" armature="0.05"/>
                  <geom name="finger_l" class="finger" size="0.0025 0.012 0.03" mass="0.015"/>
                  <geom name="pad_l" class="pad" pos="-0.0035 0 0.002" size="0.001 0.012 0.027" mass="0.002"/>
                </body>
                <body name="finger_r" pos="-0.0305 0 0.065">
                  <joint name="finger_r" type="slide" axis="1 0 0" range="0 0.026" damping="2" armature="0.05"/>
                  <geom name="finger_r" class="finger" size="0.0025 0.012 0.03" mass="0.015"/>
                  <geom name="pad_r" class="pad" pos="0.0035 0 0.002" size="0.001 0.012 0.027" mass="0.002"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <joint joint1="finger_r" joint2="finger_l"/>
  </equality>

  <actuator>
    <position name="j1" joint="j1" kp="20"/>
    <position name="j2" joint="j2" kp="60"/>
    <position name="j3" joint="j3" kp="2.5"/>
    <position name="j4" joint="j4" kp="4"/>
    <position name="j5" joint="j5" kp="2"/>
    <position name="j6" joint="j6" kp="2"/>
    <position name="gripper" joint="finger_l" kp="1000" forcerange="-6 6" ctrlrange="0 0.026"/>
  </actuator>
</mujoco>
