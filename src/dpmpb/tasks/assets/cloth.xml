<!--
  Two arms swinging a cloth (dpmpb.tasks.cloth, the paper's dynamic cloth manipulation by Musashi-W).

  x forward, y left, z up. A torso stands behind the shoulders; two identical arms, shoulders at y = +-0.25 m and 1.3 m
  high, each with a shoulder pitch and an elbow pitch (hinges about -y: positive angles raise the arm or bend the
  elbow upwards; zero = pointing straight forward). A square cloth (0.5 x 0.5 m, a 7 x 7 vertex flex) hangs from
  the two hands by its top corners. cloth.py sets the material (Young's modulus, thickness, mass, air drag) and the
  arms' servo stiffness through MjSpec and the compiled model.
-->
<mujoco model="cloth">
  <compiler angle="radian" autolimits="true"/>

  <!-- Flex elasticity needs the discrete integrator (implicit in the elastic and servo stiffness). 5 ms steps, 40 per
       0.2 s control period: stable for every material; the scheme's numerical damping leaves the swing 10-40 %
       smaller than at 1 ms (cloth.py's docstring), the price of the speed. CG took 0.2 ms of CPU per step against
       Newton's 0.27 here, with the same motion (within 0.15 degrees) and no warning for any material. -->
  <option timestep="0.005" integrator="discrete" solver="CG" tolerance="1e-6"/>

  <!-- No shadow map (with the default 4096 map a 64 x 64 frame costs 45-90 ms on this CPU) and no multisampling (the
       default 4 samples took 2.9 ms of CPU a frame here, none 0.8 ms). -->
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
  </visual>

  <default>
    <!-- Nothing collides: the cloth hangs in the air in front of the robot and never reaches the floor or the torso
         within the command ranges, and contacts with a flex would cost most of the step. -->
    <geom contype="0" conaffinity="0"/>
    <!-- Arm joints: bearing friction as light viscous damping; the servo supplies the arm's real damping. -->
    <default class="arm">
      <joint type="hinge" axis="0 -1 0" damping="0.2" armature="0.01"/>
      <geom type="capsule" rgba="0.2 0.35 0.9 1"/>
    </default>
    <default class="hand">
      <geom type="sphere" size="0.035" mass="0.1" rgba="0.95 0.95 0.95 1"/>
    </default>
  </default>

  <worldbody>
    <geom name="floor" type="plane" size="3 3 0.1" rgba="0.13 0.15 0.18 1"/>
    <body name="torso" pos="-0.12 0 0.95">
      <geom type="box" size="0.1 0.22 0.35" rgba="0.5 0.5 0.55 1"/>
      <geom type="sphere" pos="0 0 0.5" size="0.1" rgba="0.5 0.5 0.55 1"/>
    </body>

    <body name="upper_l" pos="0 0.25 1.3">
      <joint name="shoulder_l" class="arm" range="-1.6 1.6"/>
      <geom class="arm" fromto="0 0 0 0.3 0 0" size="0.035" mass="0.5"/>
      <body name="fore_l" pos="0.3 0 0">
        <joint name="elbow_l" class="arm" range="-0.4 2.0"/>
        <geom class="arm" fromto="0 0 0 0.28 0 0" size="0.03" mass="0.3"/>
        <body name="hand_l" pos="0.3 0 0">
          <geom class="hand"/>
        </body>
      </body>
    </body>
    <body name="upper_r" pos="0 -0.25 1.3">
      <joint name="shoulder_r" class="arm" range="-1.6 1.6"/>
      <geom class="arm" fromto="0 0 0 0.3 0 0" size="0.035" mass="0.5"/>
      <body name="fore_r" pos="0.3 0 0">
        <joint name="elbow_r" class="arm" range="-0.4 2.0"/>
        <geom class="arm" fromto="0 0 0 0.28 0 0" size="0.03" mass="0.3"/>
        <body name="hand_r" pos="0.3 0 0">
          <geom class="hand"/>
        </body>
      </body>
    </body>

    <!-- The cloth, laid out hanging in the y-z plane below the hands of the straight-forward arms: vertex 0 is its
         top right corner (at hand_r), vertex 6 its top left corner (at hand_l), vertices 42-48 its free bottom
         edge. Elasticity and mass are placeholders that cloth.py replaces per material. -->
    <flexcomp name="cloth" type="grid" count="7 7 1" spacing="0.083333 0.083333 0.083333" pos="0.6 0 1.05"
              euler="0 1.5707963 0" dim="2" mass="0.1" radius="0.004" rgba="1 0.5 0.08 1">
      <elasticity young="1e5" poisson="0.3" thickness="0.005" damping="0.002" elastic2d="both"/>
      <contact contype="0" conaffinity="0" selfcollide="none"/>
    </flexcomp>

    <!-- The fixed camera, from the front right and above, aimed at (0.8, 0, 1.3): the cloth's face shows whether it
         hangs, trails or spreads out in front, and the whole swing stays in the frame. cloth.py renders it
         offscreen. -->
    <camera name="camera" pos="2.4 -0.9 2.7" xyaxes="0.4903 0.8716 0 -0.5285 0.2973 0.7952" fovy="40"/>
  </worldbody>

  <!-- The hands hold the corners: a ball joint each (connect), stiff at the step's own time constant. -->
  <equality>
    <connect body1="cloth_0" body2="hand_r" anchor="0 0 0" solref="0.005 1"/>
    <connect body1="cloth_6" body2="hand_l" anchor="0 0 0" solref="0.005 1"/>
  </equality>

  <!-- Joint servos: torque = k_ref (theta_ref' - q) - k_v qdot, theta_ref' the command through a 0.1 s lag (the
       arm's motor bandwidth). cloth.py sets k_ref and k_v every step; these gains are placeholders. The torque
       limit is far above what the swings need. -->
  <actuator>
    <position name="shoulder_l" joint="shoulder_l" kp="100" kv="3" timeconst="0.1" forcerange="-60 60"/>
    <position name="elbow_l" joint="elbow_l" kp="100" kv="3" timeconst="0.1" forcerange="-60 60"/>
    <position name="shoulder_r" joint="shoulder_r" kp="100" kv="3" timeconst="0.1" forcerange="-60 60"/>
    <position name="elbow_r" joint="elbow_r" kp="100" kv="3" timeconst="0.1" forcerange="-60 60"/>
  </actuator>
</mujoco>
