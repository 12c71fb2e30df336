<!-- Wheeled base (dpmpb.tasks.wheeled): a differential drive with four passive swivel casters.
     Units: m, kg, s, N, rad. x is forward, z up; the base origin is on the floor under the drive axle.
     The floor's friction is set per condition (and jittered per episode) by the Python side. -->
<mujoco model="wheeled">
  <compiler angle="radian" autolimits="true"/>
  <!-- 10 ms steps, 20 per control period: the stiffest element (the drive suspension, 5000 N/m on about 2 kg)
       rings at 50 rad/s, well inside the stable range of a 10 ms step, and the contacts' default 20 ms time
       constant is twice the step. implicitfast integrates the velocity servos and joint damping implicitly.
       Elliptic friction cones keep the floor's friction the same in every direction (a pyramidal cone would
       make it depend on the base's heading in the world). -->
  <option timestep="0.01" integrator="implicitfast" cone="elliptic"/>

  <default>
    <!-- Only the wheels touch the floor (contype 1 vs the floor's conaffinity 1); wheels never collide with
         each other. Their own friction is irrelevant: the floor has priority and its coefficients are used. -->
    <geom contype="1" conaffinity="0" condim="3"/>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="20 20 0.1" contype="0" conaffinity="1" priority="1"
          friction="0.9 0.005 0.0001" rgba="0.55 0.5 0.45 1"/>

    <body name="base" pos="0 0 0">
      <freejoint name="base"/>
      <camera name="track" pos="-1.6 -1.6 1.4" xyaxes="1 -1 0 0.31 0.31 0.89" mode="trackcom"/>
      <!-- Chassis and torso: 50 kg with the centre of mass 0.26 m up, like a mobile manipulator's base. -->
      <geom name="chassis" class="visual" type="cylinder" size="0.28 0.08" pos="0 0 0.18" mass="40"
            rgba="0.8 0.8 0.8 1"/>
      <geom name="torso" class="visual" type="box" size="0.12 0.12 0.3" pos="0 0 0.6" mass="10"
            rgba="0.3 0.3 0.35 1"/>
      <geom name="nose" class="visual" type="box" size="0.04 0.1 0.02" pos="0.25 0 0.27" mass="0"
            rgba="0.9 0.3 0.2 1"/>

      <!-- Drive wheels on vertical sprung suspension: 5000 N/m preloaded by 3 cm presses each wheel on the floor
           with about 150 N whatever the casters do, so traction is set by the spring and the floor's friction. -->
      <body name="hub_l" pos="0 0.22 0.065">
        <joint name="susp_l" type="slide" axis="0 0 1" stiffness="5000" springref="-0.03" damping="100"
               range="-0.05 0.05"/>
        <inertial pos="0 0 0" mass="1" diaginertia="1e-3 1e-3 1e-3"/>
        <body name="wheel_l">
          <joint name="wheel_l" type="hinge" axis="0 1 0" armature="0.01"/>
          <geom name="wheel_l" type="sphere" size="0.065" mass="1" rgba="0.1 0.1 0.1 1"/>
        </body>
      </body>
      <body name="hub_r" pos="0 -0.22 0.065">
        <joint name="susp_r" type="slide" axis="0 0 1" stiffness="5000" springref="-0.03" damping="100"
               range="-0.05 0.05"/>
        <inertial pos="0 0 0" mass="1" diaginertia="1e-3 1e-3 1e-3"/>
        <body name="wheel_r">
          <joint name="wheel_r" type="hinge" axis="0 1 0" armature="0.01"/>
          <geom name="wheel_r" type="sphere" size="0.065" mass="1" rgba="0.1 0.1 0.1 1"/>
        </body>
      </body>

      <!-- Casters: a fork on a vertical swivel (hinge z) 7 cm up, the wheel's axle 3 cm behind the swivel axis
           (the trail) and 4 cm below it. Swivel joint angle 0 = wheel trailing behind the axis, the orientation
           that forward travel gives. The swivel bearing has dry friction (frictionloss, 0.5 N m, scaled by the
           floor patch and per caster on the Python side: old, stiff casters); its armature and its impedance
           (solimpfriction near 1) keep that friction stiff: a stuck caster creeps 0.2 to 2 degrees/s.
           A return spring (tendon below) pulls each caster towards angle 0. A sphere stands in for the wheel:
           it rolls only about its axle hinge and must slide to move sideways, exactly like a narrow wheel. -->
      <site name="anchor_fl" pos="0.13 0.08 0.07"/>
      <body name="fork_fl" pos="0.18 0.08 0.07">
        <joint name="swivel_fl" type="hinge" axis="0 0 1" frictionloss="0.5" solimpfriction="0.99 0.999 0.001" damping="0.01" armature="0.01"/>
        <site name="hook_fl" pos="-0.02 0 0"/>
        <inertial pos="-0.015 0 -0.02" mass="0.3" diaginertia="2e-4 2e-4 2e-4"/>
        <geom class="visual" type="capsule" fromto="0 0 0 -0.03 0 -0.04" size="0.006" rgba="0.5 0.5 0.5 1"/>
        <body name="caster_fl" pos="-0.03 0 -0.04">
          <joint name="axle_fl" type="hinge" axis="0 1 0" damping="0.0005" armature="1e-3"/>
          <geom name="caster_fl" type="sphere" size="0.03" mass="0.2" rgba="0.2 0.2 0.2 1"/>
        </body>
      </body>
      <site name="anchor_fr" pos="0.13 -0.08 0.07"/>
      <body name="fork_fr" pos="0.18 -0.08 0.07">
        <joint name="swivel_fr" type="hinge" axis="0 0 1" frictionloss="0.5" solimpfriction="0.99 0.999 0.001" damping="0.01" armature="0.01"/>
        <site name="hook_fr" pos="-0.02 0 0"/>
        <inertial pos="-0.015 0 -0.02" mass="0.3" diaginertia="2e-4 2e-4 2e-4"/>
        <geom class="visual" type="capsule" fromto="0 0 0 -0.03 0 -0.04" size="0.006" rgba="0.5 0.5 0.5 1"/>
        <body name="caster_fr" pos="-0.03 0 -0.04">
          <joint name="axle_fr" type="hinge" axis="0 1 0" damping="0.0005" armature="1e-3"/>
          <geom name="caster_fr" type="sphere" size="0.03" mass="0.2" rgba="0.2 0.2 0.2 1"/>
        </body>
      </body>
      <site name="anchor_rl" pos="-0.23 0.08 0.07"/>
      <body name="fork_rl" pos="-0.18 0.08 0.07">
        <joint name="swivel_rl" type="hinge" axis="0 0 1" frictionloss="0.5" solimpfriction="0.99 0.999 0.001" damping="0.01" armature="0.01"/>
        <site name="hook_rl" pos="-0.02 0 0"/>
        <inertial pos="-0.015 0 -0.02" mass="0.3" diaginertia="2e-4 2e-4 2e-4"/>
        <geom class="visual" type="capsule" fromto="0 0 0 -0.03 0 -0.04" size="0.006" rgba="0.5 0.5 0.5 1"/>
        <body name="caster_rl" pos="-0.03 0 -0.04">
          <joint name="axle_rl" type="hinge" axis="0 1 0" damping="0.0005" armature="1e-3"/>
          <geom name="caster_rl" type="sphere" size="0.03" mass="0.2" rgba="0.2 0.2 0.2 1"/>
        </body>
      </body>
      <site name="anchor_rr" pos="-0.23 -0.08 0.07"/>
      <body name="fork_rr" pos="-0.18 -0.08 0.07">
        <joint name="swivel_rr" type="hinge" axis="0 0 1" frictionloss="0.5" solimpfriction="0.99 0.999 0.001" damping="0.01" armature="0.01"/>
        <site name="hook_rr" pos="-0.02 0 0"/>
        <inertial pos="-0.015 0 -0.02" mass="0.3" diaginertia="2e-4 2e-4 2e-4"/>
        <geom class="visual" type="capsule" fromto="0 0 0 -0.03 0 -0.04" size="0.006" rgba="0.5 0.5 0.5 1"/>
        <body name="caster_rr" pos="-0.03 0 -0.04">
          <joint name="axle_rr" type="hinge" axis="0 1 0" damping="0.0005" armature="1e-3"/>
          <geom name="caster_rr" type="sphere" size="0.03" mass="0.2" rgba="0.2 0.2 0.2 1"/>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- Caster return springs: a zero-rest-length tension spring from a point on the fork 2 cm behind the swivel
         axis to a point on the chassis 5 cm behind it. Its energy k L^2 / 2 gives a torque k (0.02)(0.05) sin(a)
         = 0.3 sin(a) N m towards angle 0 (k = 300 N/m, scaled like the friction): forward travel is helped by it,
         backing out of a sideways caster has to turn the caster against it. It is weaker than the bearing
         friction, so it never swings a caster on its own (a stronger one swung leading casters round through
         angle 0, and turning in place freed the base). -->
    <spatial name="return_fl" stiffness="300" springlength="0 0"><site site="anchor_fl"/><site site="hook_fl"/></spatial>
    <spatial name="return_fr" stiffness="300" springlength="0 0"><site site="anchor_fr"/><site site="hook_fr"/></spatial>
    <spatial name="return_rl" stiffness="300" springlength="0 0"><site site="anchor_rl"/><site site="hook_rl"/></spatial>
    <spatial name="return_rr" stiffness="300" springlength="0 0"><site site="anchor_rr"/><site site="hook_rr"/></spatial>
    <!-- The base controller works in body coordinates: the mean and half the difference of the wheel angles. -->
    <fixed name="translation"><joint joint="wheel_l" coef="0.5"/><joint joint="wheel_r" coef="0.5"/></fixed>
    <fixed name="rotation"><joint joint="wheel_l" coef="-0.5"/><joint joint="wheel_r" coef="0.5"/></fixed>
  </tendon>

  <actuator>
    <!-- The base's own low-level controller: velocity servos on the translation and rotation coordinates
         (ctrl = target wheel rate, rad/s), each with its own torque budget. Translation: 6.5 N m on the pair,
         a push of 100 N on the floor (about 2 m/s^2); rotation: 5.2 N m, a yaw moment of 18 N m. Separate
         budgets mean that a saturated backward push does not lose the heading. -->
    <velocity name="translation" tendon="translation" kv="20" forcerange="-6.5 6.5"/>
    <velocity name="rotation" tendon="rotation" kv="20" forcerange="-5.2 5.2"/>
  </actuator>
</mujoco>
