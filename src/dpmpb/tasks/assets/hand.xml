<!--
  Flexible musculoskeletal hand (dpmpb.tasks.hand): a fixed forearm, a 2-DOF wrist (pitch = flexion/extension,
  yaw = radial/ulnar deviation), two fingers and a thumb, driven by 8 tendons whose muscles are series-elastic
  position actuators. Objects are added to the palm by dpmpb/tasks/hand.py (MjSpec), one per condition.

  Frames: in the forearm frame x points to the fingers, y to the radial (thumb) side, z to the back of the hand;
  the palm faces -z. Positive wrist pitch flexes the hand towards the palm, positive yaw deviates it radially,
  positive finger angles flex (curl towards the palm).
-->
<mujoco model="flexible_hand">
  <compiler angle="radian" autolimits="true"/>

  <!-- 5 ms steps with the implicit-in-velocity integrator: the muscle and joint damping are integrated implicitly,
       so the light fingers on their tendon springs stay stable at 40 substeps per 0.2 s control period.
       filterparent is disabled because the grasped object is a child body of the palm and must still touch it;
       which pairs collide is decided by contype/conaffinity below instead. -->
  <option timestep="0.005" integrator="implicitfast" gravity="0 0 -9.81">
    <flag filterparent="disable"/>
  </option>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <default>
    <!-- Hand geoms have contype 1 and conaffinity 0, object geoms the reverse: the hand touches the object, but
         never itself (a fist closing on nothing reads zero on every touch sensor) and the object never the
         forearm. Soft-ish contacts (10 ms) stand for the silicone skin of the real hand and keep the grip forces
         smooth at this timestep. -->
    <geom contype="1" conaffinity="0" condim="3" friction="1.0 0.01 0.001" solref="0.01 1" solimp="0.9 0.95 0.002"
          rgba="0.85 0.75 0.65 1"/>
    <default class="object">
      <geom contype="0" conaffinity="1" rgba="0.45 0.35 0.25 1"/>
    </default>
    <!-- Touch pads: boxes enclosing a segment's capsule; a touch sensor sums the normal forces of the contacts
         of its body whose point lies inside the box. -->
    <default class="pad">
      <site type="box" rgba="0.2 0.6 0.9 0.25"/>
    </default>
    <!-- Finger joints: a weak passive spring (ligaments) that opens the finger when both its muscles are slack,
         and damping. The armature (reflected inertia of the tendon drive) keeps the 10-25 g phalanges well
         conditioned: MuJoCo's joint limits and contacts are mass-normalised, and without it a 30 N flexor pulls a
         phalanx 0.25 rad through its limit. -->
    <default class="finger">
      <joint type="hinge" axis="0 1 0" range="0 1.6" stiffness="0.02" damping="0.006" armature="5e-4"/>
      <geom type="capsule" size="0.009"/>
    </default>
    <default class="thumb">
      <joint type="hinge" axis="0 -1 0" range="-0.3 1.5" stiffness="0.02" damping="0.006" armature="5e-4"/>
      <geom type="capsule" size="0.010"/>
    </default>
    <!-- Muscle sites (origins, guides, pulleys, insertions): the wrist tendons are routed through them. -->
    <default class="muscle">
      <site type="sphere" size="0.003" rgba="0.8 0.2 0.2 1"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 -0.4 0.9" dir="0 0.4 -0.9"/>
    <camera name="side" pos="0.0 -0.42 0.36" xyaxes="1 0 0 0 0.15 1"/>

    <!-- The forearm is fixed and rolled 45 degrees about its axis (half pronated), so that gravity loads both wrist
         joints: a grasped mass pulls the hand into flexion (pitch) and ulnar deviation (yaw). -->
    <body name="forearm" pos="0 0 0.3" euler="0.7854 0 0">
      <geom name="forearm" type="capsule" fromto="-0.22 0 0 -0.02 0 0" size="0.028" contype="0" conaffinity="0"/>
      <!-- Muscle origins near the elbow and guides (retinacula) just before the wrist; with the pulleys just after
           it on the palm they keep each wrist muscle's line of action about 15 mm from the pitch axis and 21 mm
           from the yaw axis over the whole range of motion, so that no muscle loses its moment arm at the ends of
           the range (the larger yaw arm makes the wrist stiffer in deviation, as a human wrist is). -->
      <site name="FCR_origin" class="muscle" pos="-0.20 0.018 -0.012"/>
      <site name="FCU_origin" class="muscle" pos="-0.20 -0.018 -0.012"/>
      <site name="ECR_origin" class="muscle" pos="-0.20 0.018 0.012"/>
      <site name="ECU_origin" class="muscle" pos="-0.20 -0.018 0.012"/>
      <site name="FCR_guide" class="muscle" pos="-0.012 0.022 -0.016"/>
      <site name="FCU_guide" class="muscle" pos="-0.012 -0.022 -0.016"/>
      <site name="ECR_guide" class="muscle" pos="-0.012 0.022 0.016"/>
      <site name="ECU_guide" class="muscle" pos="-0.012 -0.022 0.016"/>

      <!-- Both wrist joints sit in one body at the same point (a universal joint). Damping stands for the joint
           capsule; limits follow a human wrist (flexion/extension 57 deg, ulnar 34 deg, radial 23 deg). -->
      <body name="palm">
        <joint name="wrist_pitch" type="hinge" axis="0 1 0" range="-1.0 1.0" damping="0.03" armature="1e-4"/>
        <joint name="wrist_yaw" type="hinge" axis="0 0 1" range="-0.6 0.4" damping="0.03" armature="1e-4"/>
        <geom name="palm" type="box" pos="0.045 0 0" size="0.045 0.04 0.012" mass="0.12"/>
        <site name="FCR_pulley" class="muscle" pos="0.012 0.022 -0.016"/>
        <site name="FCU_pulley" class="muscle" pos="0.012 -0.022 -0.016"/>
        <site name="ECR_pulley" class="muscle" pos="0.012 0.022 0.016"/>
        <site name="ECU_pulley" class="muscle" pos="0.012 -0.022 0.016"/>
        <site name="FCR_insertion" class="muscle" pos="0.04 0.024 -0.013"/>
        <site name="FCU_insertion" class="muscle" pos="0.04 -0.024 -0.013"/>
        <site name="ECR_insertion" class="muscle" pos="0.04 0.024 0.013"/>
        <site name="ECU_insertion" class="muscle" pos="0.04 -0.024 0.013"/>
        <!-- Three palm pads across the palm (radial, centre, ulnar): a handle lying across the palm presses on
             its radial and ulnar edges, a ball on its centre, and a tool whose mass sits to one side (a hammer's
             head) or a push that rolls the object in the grip moves the load from one edge to the other. -->
        <site name="touch_palm_radial" class="pad" pos="0.045 0.028 -0.014" size="0.047 0.014 0.006"/>
        <site name="touch_palm_center" class="pad" pos="0.045 0 -0.014" size="0.047 0.014 0.006"/>
        <site name="touch_palm_ulnar" class="pad" pos="0.045 -0.028 -0.014" size="0.047 0.014 0.006"/>

        <body name="index_proximal" pos="0.09 0.02 -0.004">
          <joint name="index_mcp" class="finger"/>
          <geom class="finger" fromto="0 0 0 0.045 0 0" mass="0.015"/>
          <site name="touch_index_proximal" class="pad" pos="0.0225 0 0" size="0.032 0.011 0.011"/>
          <body name="index_distal" pos="0.045 0 0">
            <joint name="index_pip" class="finger"/>
            <geom class="finger" fromto="0 0 0 0.035 0 0" mass="0.01"/>
            <site name="touch_index_distal" class="pad" pos="0.0175 0 0" size="0.027 0.011 0.011"/>
          </body>
        </body>
        <body name="ring_proximal" pos="0.09 -0.02 -0.004">
          <joint name="ring_mcp" class="finger"/>
          <geom class="finger" fromto="0 0 0 0.045 0 0" mass="0.015"/>
          <site name="touch_ring_proximal" class="pad" pos="0.0225 0 0" size="0.032 0.011 0.011"/>
          <body name="ring_distal" pos="0.045 0 0">
            <joint name="ring_pip" class="finger"/>
            <geom class="finger" fromto="0 0 0 0.035 0 0" mass="0.01"/>
            <site name="touch_ring_distal" class="pad" pos="0.0175 0 0" size="0.027 0.011 0.011"/>
          </body>
        </body>
        <!-- The thumb hangs from the palm behind the object's seat and curls towards +x, closing the grip from the
             side opposite the fingers. -->
        <body name="thumb_proximal" pos="0.032 0 -0.014">
          <joint name="thumb_cmc" class="thumb"/>
          <geom class="thumb" fromto="0 0 0 0 0 -0.04" mass="0.015"/>
          <site name="touch_thumb_proximal" class="pad" pos="0 0 -0.02" size="0.012 0.012 0.031"/>
          <body name="thumb_distal" pos="0 0 -0.04">
            <joint name="thumb_ip" class="thumb"/>
            <geom class="thumb" fromto="0 0 0 0 0 -0.03" mass="0.01"/>
            <site name="touch_thumb_distal" class="pad" pos="0 0 -0.015" size="0.012 0.012 0.026"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- Wrist muscles: spatial tendons from the forearm through the guides and pulleys to the palm, one at each
         corner (flexor/extensor x radial/ulnar), so each pulls on both wrist joints and their moment arms change
         with posture. -->
    <spatial name="FCR" width="0.002" rgba="0.8 0.2 0.2 1">
      <site site="FCR_origin"/><site site="FCR_guide"/><site site="FCR_pulley"/><site site="FCR_insertion"/>
    </spatial>
    <spatial name="FCU" width="0.002" rgba="0.8 0.2 0.2 1">
      <site site="FCU_origin"/><site site="FCU_guide"/><site site="FCU_pulley"/><site site="FCU_insertion"/>
    </spatial>
    <spatial name="ECR" width="0.002" rgba="0.8 0.2 0.2 1">
      <site site="ECR_origin"/><site site="ECR_guide"/><site site="ECR_pulley"/><site site="ECR_insertion"/>
    </spatial>
    <spatial name="ECU" width="0.002" rgba="0.8 0.2 0.2 1">
      <site site="ECU_origin"/><site site="ECU_guide"/><site site="ECU_pulley"/><site site="ECU_insertion"/>
    </spatial>
    <!-- Finger muscles: fixed tendons (constant moment arms in metres per radian). The finger flexor and extensor
         each drive both fingers through a differential (the sum of the joint terms), so a finger blocked by the
         object stops while the other keeps closing: the adaptive grasp of an under-actuated hand. Like the
         forearm's extrinsic finger muscles they also cross the wrist, coupling grip and wrist pitch. -->
    <fixed name="FDP">
      <joint joint="wrist_pitch" coef="-0.008"/>
      <joint joint="index_mcp" coef="-0.010"/><joint joint="index_pip" coef="-0.007"/>
      <joint joint="ring_mcp" coef="-0.010"/><joint joint="ring_pip" coef="-0.007"/>
    </fixed>
    <fixed name="EDC">
      <joint joint="wrist_pitch" coef="0.008"/>
      <joint joint="index_mcp" coef="0.010"/><joint joint="index_pip" coef="0.005"/>
      <joint joint="ring_mcp" coef="0.010"/><joint joint="ring_pip" coef="0.005"/>
    </fixed>
    <fixed name="FPL">
      <joint joint="wrist_pitch" coef="-0.004"/>
      <joint joint="thumb_cmc" coef="-0.012"/><joint joint="thumb_ip" coef="-0.008"/>
    </fixed>
    <fixed name="EPL">
      <joint joint="wrist_pitch" coef="0.004"/>
      <joint joint="thumb_cmc" coef="0.012"/><joint joint="thumb_ip" coef="0.006"/>
    </fixed>
  </tendon>

  <actuator>
    <!-- Series-elastic muscles: a position actuator on the tendon length is a spring of stiffness kp between the
         motor's target length (ctrl) and the tendon, with damping kv. forcerange [-fmax, 0] lets a muscle only
         pull: a tendon shorter than its target goes slack, so tension is a one-sided, piecewise-linear
         (nonlinear) function of the length error, and an antagonist pair loses half its stiffness when one side
         slackens. The wrist muscles are stiffer than the finger muscles. -->
    <position name="FCR" tendon="FCR" kp="3000" kv="40" forcerange="-200 0"/>
    <position name="FCU" tendon="FCU" kp="3000" kv="40" forcerange="-200 0"/>
    <position name="ECR" tendon="ECR" kp="3000" kv="40" forcerange="-200 0"/>
    <position name="ECU" tendon="ECU" kp="3000" kv="40" forcerange="-200 0"/>
    <position name="FDP" tendon="FDP" kp="800" kv="8" forcerange="-100 0"/>
    <position name="EDC" tendon="EDC" kp="800" kv="8" forcerange="-100 0"/>
    <position name="FPL" tendon="FPL" kp="800" kv="8" forcerange="-100 0"/>
    <position name="EPL" tendon="EPL" kp="800" kv="8" forcerange="-100 0"/>
  </actuator>

  <sensor>
    <touch name="palm_radial" site="touch_palm_radial"/>
    <touch name="palm_center" site="touch_palm_center"/>
    <touch name="palm_ulnar" site="touch_palm_ulnar"/>
    <touch name="index_proximal" site="touch_index_proximal"/>
    <touch name="index_distal" site="touch_index_distal"/>
    <touch name="ring_proximal" site="touch_ring_proximal"/>
    <touch name="ring_distal" site="touch_ring_distal"/>
    <touch name="thumb_proximal" site="touch_thumb_proximal"/>
    <touch name="thumb_distal" site="touch_thumb_distal"/>
  </sensor>
</mujoco>
