<!--
  A musculoskeletal right arm at a desk with a lidded box, for dpmpb.tasks.musclearm (the paper's MusashiLarm
  imitation experiment).

  x forward, y left, z up, origin at the right shoulder joint; the desk's top is 0.38 m below it. Five joints (ranges
  set by musclearm.py): shoulder pitch (flexion, the arm swings forward), roll (abduction, the elbow goes out to the
  right), yaw (internal rotation of the upper arm), elbow flexion and forearm rotation (pronation). They carry no
  motors: the ten muscles (fixed tendons with series-elastic position actuators that only pull) are added by
  musclearm.py, which owns their geometry. The box is a mocap body (musclearm.py places it at reset); its lid hangs
  on a hinge along the box's near top edge and opens towards the arm.
-->
<mujoco model="musclearm">
  <!-- implicitfast integrates the muscles' and joints' damping implicitly; 100 physics steps of 2 ms make one
       0.2 s control period. -->
  <option timestep="0.002" integrator="implicitfast"/>
  <compiler angle="radian" autolimits="true"/>
  <!-- A cheap camera: no shadow map (with the default 4096 one a 64x64 frame costs 45-90 ms on a small CPU), no
       multisampling (4 samples: 2 to 4 ms a frame in software rendering) and coarse spheres; about 0.5 ms a frame. -->
  <visual>
    <quality shadowsize="0" offsamples="0" numslices="8" numstacks="8"/>
    <global offwidth="640" offheight="480"/>
  </visual>

  <default>
    <!-- Only the hand and the forearm touch anything (contype 1), and only the desk, the box and the lid
         (conaffinity 1) are touched: the arm's links never collide with each other or with the torso. -->
    <geom contype="0" conaffinity="0" friction="0.8 0.005 0.0001" solref="0.01 1"/>
    <joint damping="0.3" armature="0.02"/>
    <default class="arm">
      <geom rgba="0.92 0.92 0.88 1"/>
    </default>
    <default class="touching">
      <geom contype="1" conaffinity="0"/>
    </default>
    <default class="touched">
      <geom contype="0" conaffinity="1"/>
    </default>
  </default>

  <worldbody>
    <light pos="0.6 0.6 1.2" dir="-0.4 -0.4 -1" directional="true" diffuse="0.8 0.8 0.8"/>
    <light pos="0.3 -0.8 0.6" dir="0 1 -0.3" directional="true" diffuse="0.3 0.3 0.3"/>
    <!-- The fixed camera: in front of the desk and to the arm's right, looking back at the box and the arm, so the
         lid's angle, the hand and the elbow's height all show at 64x64. -->
    <camera name="camera" pos="0.8 -0.55 0.1" xyaxes="0.666 0.746 -0.000 -0.292 0.261 0.920" fovy="45"/>

    <geom name="floor" type="plane" pos="0 0 -1.15" size="3 3 0.1" rgba="0.16 0.17 0.2 1"/>
    <geom name="desk" class="touched" type="box" pos="0.5 0.0 -0.4" size="0.32 0.45 0.02" rgba="0.55 0.42 0.3 1"/>
    <geom name="torso" type="box" pos="-0.06 0.19 -0.18" size="0.09 0.17 0.26" rgba="0.3 0.3 0.34 1"/>
    <geom name="head" type="sphere" pos="-0.04 0.19 0.22" size="0.1" rgba="0.3 0.3 0.34 1"/>

    <body name="upper_arm" pos="0 0 0">
      <joint name="shoulder_pitch" type="hinge" axis="0 -1 0"/>
      <joint name="shoulder_roll" type="hinge" axis="-1 0 0"/>
      <joint name="shoulder_yaw" type="hinge" axis="0 0 1"/>
      <geom name="shoulder" class="arm" type="sphere" size="0.045" mass="0.2" rgba="0.85 0.2 0.15 1"/>
      <geom name="upper_arm" class="arm" type="capsule" fromto="0 0 -0.02 0 0 -0.28" size="0.035" mass="1.2"/>
      <body name="forearm" pos="0 0 -0.30">
        <joint name="elbow" type="hinge" axis="0 -1 0"/>
        <joint name="forearm_rot" type="hinge" axis="0 0 1"/>
        <geom name="elbow" class="arm" type="sphere" size="0.038" mass="0.1" rgba="0.85 0.2 0.15 1"/>
        <geom name="forearm" class="touching" type="capsule" fromto="0 0 -0.02 0 0 -0.23" size="0.03" mass="0.6"
              rgba="0.92 0.92 0.88 1"/>
        <!-- A mitten-like hand on the forearm's axis: its centre, 0.30 m from the elbow, is the hand point of the
             scripted teacher; forearm rotation turns its broad face. -->
        <geom name="hand" class="touching" type="box" pos="0 0 -0.30" size="0.018 0.045 0.06" mass="0.3"
              rgba="0.85 0.2 0.15 1"/>
        <site name="hand" pos="0 0 -0.30" size="0.01"/>
      </body>
      <site name="elbow" pos="0 0 -0.30" size="0.01"/>
    </body>

    <!-- The box (outside 0.16 deep x 0.22 wide x 0.10 high) sits on the desk; its frame is at the centre of its
         bottom. Its walls are touched by the hand and the forearm, so an arm cannot reach through them. -->
    <body name="box" mocap="true" pos="0.38 -0.05 -0.38">
      <geom name="box_floor" class="touched" type="box" pos="0 0 0.005" size="0.08 0.11 0.005" rgba="0.15 0.35 0.8 1"/>
      <geom name="box_near" class="touched" type="box" pos="-0.075 0 0.05" size="0.005 0.11 0.05" rgba="0.15 0.35 0.8 1"/>
      <geom name="box_far" class="touched" type="box" pos="0.075 0 0.05" size="0.005 0.11 0.05" rgba="0.15 0.35 0.8 1"/>
      <geom name="box_left" class="touched" type="box" pos="0 0.105 0.05" size="0.08 0.005 0.05" rgba="0.15 0.35 0.8 1"/>
      <geom name="box_right" class="touched" type="box" pos="0 -0.105 0.05" size="0.08 0.005 0.05"
            rgba="0.15 0.35 0.8 1"/>
      <!-- The lid: a light plate (0.16 x 0.22 m, 0.12 kg) hinged along the near top edge. Angle 0 is closed (the
           plate lies on the box, towards +x); it opens upwards and towards the arm up to its stop (the joint's range,
           set by musclearm.py: LID_OPEN = 100 deg), where it rests leaning 10 deg back past the vertical. Pushed
           forward past the vertical it falls shut. -->
      <body name="lid" pos="-0.08 0 0.10">
        <joint name="lid" type="hinge" axis="0 -1 0" damping="0.02" armature="0.0005"/>
        <geom name="lid" class="touched" type="box" pos="0.08 0 0.006" size="0.08 0.11 0.006" mass="0.12"
              rgba="0.98 0.8 0.1 1"/>
      </body>
    </body>
  </worldbody>
</mujoco>
