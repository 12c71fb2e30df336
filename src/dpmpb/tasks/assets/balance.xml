<!--
  A compact standing humanoid for dpmpb.tasks.balance (the paper's Musashi balance experiment).

  x forward, y left, z up; the ankles sit at x = 0, y = +-0.09 m, 0.08 m above the floor. The waist and the legs
  are one rigid piece on a free joint, a torso sits on a springy spine pitch joint, and two feet hang on two-axis
  ankles. The ankles carry no motors: the eight ankle muscles (tendons and position actuators) are added by
  balance.py, which owns their geometry, as it applies the condition (spine pitch, ankle offset, sole) through
  MjSpec before compiling.
-->
<mujoco model="balance">
  <!-- implicitfast integrates the muscle and joint damping implicitly, so a 5 ms step stays stable with stiff
       muscles; 40 physics steps make one 0.2 s control period (a step at 2 ms gives the same motion). -->
  <option timestep="0.005" integrator="implicitfast"/>
  <compiler angle="radian" autolimits="true"/>

  <default>
    <!-- Body geoms touch only the floor, never each other (contype 2 / conaffinity 1 against the floor's 1 / 2):
         the contacts that matter are the sole-floor ones, and a fallen body still lands on the floor. High
         friction: the feet must not slide, the experiment is about tipping, not slipping. -->
    <geom contype="2" conaffinity="1" friction="1.0 0.005 0.0001" rgba="0.75 0.75 0.8 1"/>
    <!-- A little viscous damping in every joint (bearing friction); the muscles supply the ankles' real damping. -->
    <joint damping="0.5" armature="0.01"/>
  </default>

  <worldbody>
    <light pos="0 -1.5 2.5" dir="0 0.6 -1"/>
    <geom name="floor" type="plane" size="3 3 0.1" contype="1" conaffinity="2" rgba="0.35 0.4 0.45 1"/>

    <!-- The waist, where the experiment pushes. The legs are rigid (no knee or hip joints): only the ankles
         balance the body, as in the paper's balance model. With both ankle pitch axes on one line the body sways
         forward and back; sideways the two ankles lock it, so z_y moves only by the muscles' roll torques. -->
    <body name="waist" pos="0 0 0.62">
      <freejoint name="root"/>
      <geom name="waist" type="box" size="0.07 0.13 0.05" mass="6"/>
      <geom name="leg_l" type="capsule" fromto="0 0.09 -0.02 0 0.09 -0.50" size="0.04" mass="4"/>
      <geom name="leg_r" type="capsule" fromto="0 -0.09 -0.02 0 -0.09 -0.50" size="0.04" mass="4"/>

      <!-- Spine pitch: a stiff spring whose rest angle is the condition's spine pitch (springref, set by
           balance.py). The heavy torso (12 kg, centre 0.2 m above the joint) keeps its posture but wobbles a
           little: part of the body's flexibility. -->
      <body name="torso" pos="0 0 0.05">
        <joint name="spine_pitch" type="hinge" axis="0 1 0" stiffness="2000" damping="20"/>
        <geom name="torso" type="box" pos="0 0 0.2" size="0.07 0.13 0.18" mass="12"/>
        <geom name="head" type="sphere" pos="0 0 0.47" size="0.08" mass="0.01"/>
      </body>

      <!-- Feet: ankle pitch (about y) then ankle roll (about x), both at the ankle centre above the middle of the
           foot, so that the standing ZMP sits mid-foot. Each foot carries a sole plate (0.32 x 0.10 m, large for
           the body so that the ankle offsets' leaning stays inside it) whose four corner contacts with the floor
           give the centre of pressure. The plate is rigid on the foot (hard soles) or, for soft soles, held by
           springy pitch and roll joints at its centre on the floor (added by balance.py): a compliance in series
           with the ankle, as a soft shoe adds. -->
      <body name="foot_l" pos="0 0.09 -0.54">
        <joint name="ankle_pitch_l" type="hinge" axis="0 1 0"/>
        <joint name="ankle_roll_l" type="hinge" axis="1 0 0"/>
        <geom name="instep_l" type="box" pos="0 0 -0.03" size="0.06 0.04 0.03" mass="0.6"/>
        <body name="sole_l" pos="0 0 -0.08">
          <geom name="sole_l" type="box" pos="0 0 0.01" size="0.16 0.05 0.01" mass="0.4"/>
        </body>
      </body>
      <body name="foot_r" pos="0 -0.09 -0.54">
        <joint name="ankle_pitch_r" type="hinge" axis="0 1 0"/>
        <joint name="ankle_roll_r" type="hinge" axis="1 0 0"/>
        <geom name="instep_r" type="box" pos="0 0 -0.03" size="0.06 0.04 0.03" mass="0.6"/>
        <body name="sole_r" pos="0 0 -0.08">
          <geom name="sole_r" type="box" pos="0 0 0.01" size="0.16 0.05 0.01" mass="0.4"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
