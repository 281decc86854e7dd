<!--
  A 650 kg, 4 m, front-steered, front-driven passenger car (the paper's vehicle).

  Numbers (tasks/car.py reads them back from the compiled model; tests check them):
    wheelbase 2.5 m, CG at the centre (l_f = l_b = 1.25 m), track 1.5 m,
    wheel radius 0.3 m; sprung chassis 586 kg; unsprung 16 kg per corner (wheel 12 kg,
    front upright 3 kg + knuckle 1 kg, rear upright 4 kg, so the CG stays centred):
    650 kg in all.
    Chassis yaw inertia 878 kg m^2, chosen so the whole car's yaw inertia about its
    CG is m * l_f * l_b = 1015.6 kg m^2 (the unsprung masses add 138 kg m^2).
    Suspension per corner: 20 kN/m spring (1.9 Hz ride), 1.4 kNs/m damper (zeta ~ 0.4),
    spring preload so the static ride position is qpos = 0; +/-0.12 m bump stops.
    Steering: knuckle hinge about the vertical, position servo (Ackermann per wheel is
    computed in tasks/car.py from one command delta_f).
    Drive/brake: velocity servos on all four wheel hinges; tasks/car.py sets their
    targets so the front wheels hold the commanded slip and the rear wheels roll free.

  Wheels collide with the ground through a sphere (one contact point straight below
  the hub, as a point-contact tyre model assumes); the cylinder is visual only.
  Wheel contact dimension is set by the tyre mode: condim 3 ("contact": MuJoCo
  friction is the tyre) or condim 1 ("magic_formula": the contact carries only the
  normal load and tasks/tyre.py applies the tyre forces).

  Collision filtering: ground contype 1; chassis contype 4 and wheels contype 2, both
  with conaffinity 1, so they touch the ground but never each other.
-->
<mujoco model="car">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic"/>
  <size memory="4M"/>
  <!-- Fixed extent: the road geoms would otherwise make it hundreds of metres, and
       the renderer scales its near/far planes by it (clipping the car away). -->
  <statistic extent="10" center="0 0 0.5"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="2048"/>
    <map znear="0.01" zfar="300"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.7 0.9" rgb2="0.9 0.95 1.0" width="256" height="256"/>
    <texture name="grass" type="2d" builtin="checker" rgb1="0.30 0.45 0.25" rgb2="0.27 0.42 0.22" width="256" height="256"/>
    <material name="grass" texture="grass" texrepeat="4000 4000"/>
    <material name="asphalt" rgba="0.25 0.25 0.27 1"/>
    <material name="paint_white" rgba="0.95 0.95 0.95 1" emission="0.3"/>
    <material name="paint_yellow" rgba="0.95 0.80 0.10 1" emission="0.3"/>
    <material name="body" rgba="0.75 0.10 0.10 1" specular="0.5"/>
    <material name="glass" rgba="0.15 0.20 0.30 1"/>
    <material name="tyre" rgba="0.08 0.08 0.08 1"/>
    <material name="rim" rgba="0.7 0.7 0.72 1"/>
  </asset>

  <default>
    <default class="car">
      <geom contype="0" conaffinity="0" group="1"/>
      <default class="wheel_collision">
        <geom type="sphere" size="0.3" contype="2" conaffinity="1" group="3" condim="3"
              friction="1.0 0.005 0.0001" solref="0.01 1" priority="1"/>
      </default>
      <default class="wheel_visual">
        <geom type="cylinder" size="0.3 0.1" euler="1.5707963 0 0" material="tyre"/>
      </default>
      <default class="suspension">
        <joint type="slide" axis="0 0 1" stiffness="20000" springref="-0.0719" damping="1400"
               range="-0.12 0.12" armature="0.1"/>
      </default>
      <default class="spin">
        <joint type="hinge" axis="0 1 0" armature="0.01"/>
      </default>
      <default class="steer">
        <joint type="hinge" axis="0 0 1" range="-0.6 0.6" damping="5" armature="0.05"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light name="sun" directional="true" pos="0 0 50" dir="-0.3 -0.2 -1" diffuse="0.8 0.8 0.8" castshadow="false"/>
    <!-- The plane's third size is only its rendering grid's spacing (MuJoCo draws at most 200 x
         200 quads over it): at 1 m that is 80 000 triangles every frame, half of a software-rendered
         chase-camera frame; at 250 m the frames differ by at most 4 of 255 and take half the time. -->
    <geom name="ground" type="plane" size="5000 5000 250" material="grass" contype="1" conaffinity="1"
          friction="1.0 0.005 0.0001"/>

    <body name="chassis" pos="0 0 0.5" childclass="car">
      <freejoint name="root"/>
      <inertial pos="0 0 0" mass="586" diaginertia="180 850 878"/>
      <geom name="body_lower" type="box" size="2.0 0.85 0.2" pos="0 0 0.05" material="body"
            contype="4" conaffinity="1" group="1" mass="0"/>
      <geom name="cabin" type="box" size="1.0 0.75 0.2" pos="-0.2 0 0.45" material="glass"/>
      <site name="cg" pos="0 0 0" size="0.05"/>
      <camera name="chase" pos="-8 0 2.8" xyaxes="0 -1 0 0.3 0 1" fovy="55"/>
      <camera name="top" pos="0 0 60" xyaxes="1 0 0 0 1 0" mode="trackcom"/>

      <body name="upright_fl" pos="1.25 0.75 -0.2">
        <joint name="susp_fl" class="suspension"/>
        <inertial pos="0 0 0" mass="3" diaginertia="0.05 0.05 0.05"/>
        <body name="knuckle_fl">
          <joint name="steer_fl" class="steer"/>
          <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
          <body name="wheel_fl">
            <joint name="spin_fl" class="spin"/>
            <inertial pos="0 0 0" mass="12" diaginertia="0.45 0.8 0.45"/>
            <geom name="tyre_fl" class="wheel_collision"/>
            <geom name="tyre_fl_visual" class="wheel_visual"/>
            <geom type="box" size="0.2 0.105 0.03" material="rim"/>
            <site name="hub_fl" size="0.03"/>
            <site name="touch_fl" type="sphere" size="0.33" group="4"/>
          </body>
        </body>
      </body>

      <body name="upright_fr" pos="1.25 -0.75 -0.2">
        <joint name="susp_fr" class="suspension"/>
        <inertial pos="0 0 0" mass="3" diaginertia="0.05 0.05 0.05"/>
        <body name="knuckle_fr">
          <joint name="steer_fr" class="steer"/>
          <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
          <body name="wheel_fr">
            <joint name="spin_fr" class="spin"/>
            <inertial pos="0 0 0" mass="12" diaginertia="0.45 0.8 0.45"/>
            <geom name="tyre_fr" class="wheel_collision"/>
            <geom name="tyre_fr_visual" class="wheel_visual"/>
            <geom type="box" size="0.2 0.105 0.03" material="rim"/>
            <site name="hub_fr" size="0.03"/>
            <site name="touch_fr" type="sphere" size="0.33" group="4"/>
          </body>
        </body>
      </body>

      <body name="upright_rl" pos="-1.25 0.75 -0.2">
        <joint name="susp_rl" class="suspension"/>
        <inertial pos="0 0 0" mass="4" diaginertia="0.06 0.06 0.06"/>
        <body name="wheel_rl">
          <joint name="spin_rl" class="spin"/>
          <inertial pos="0 0 0" mass="12" diaginertia="0.45 0.8 0.45"/>
          <geom name="tyre_rl" class="wheel_collision"/>
          <geom name="tyre_rl_visual" class="wheel_visual"/>
          <geom type="box" size="0.2 0.105 0.03" material="rim"/>
          <site name="hub_rl" size="0.03"/>
          <site name="touch_rl" type="sphere" size="0.33" group="4"/>
        </body>
      </body>

      <body name="upright_rr" pos="-1.25 -0.75 -0.2">
        <joint name="susp_rr" class="suspension"/>
        <inertial pos="0 0 0" mass="4" diaginertia="0.06 0.06 0.06"/>
        <body name="wheel_rr">
          <joint name="spin_rr" class="spin"/>
          <inertial pos="0 0 0" mass="12" diaginertia="0.45 0.8 0.45"/>
          <geom name="tyre_rr" class="wheel_collision"/>
          <geom name="tyre_rr_visual" class="wheel_visual"/>
          <geom type="box" size="0.2 0.105 0.03" material="rim"/>
          <site name="hub_rr" size="0.03"/>
          <site name="touch_rr" type="sphere" size="0.33" group="4"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="steer_fl" joint="steer_fl" kp="3000" kv="60" ctrlrange="-0.6 0.6"/>
    <position name="steer_fr" joint="steer_fr" kp="3000" kv="60" ctrlrange="-0.6 0.6"/>
    <velocity name="drive_fl" joint="spin_fl" kv="2000"/>
    <velocity name="drive_fr" joint="spin_fr" kv="2000"/>
    <velocity name="roll_rl" joint="spin_rl" kv="2000"/>
    <velocity name="roll_rr" joint="spin_rr" kv="2000"/>
  </actuator>

  <sensor>
    <framepos name="cg_pos" objtype="site" objname="cg"/>
    <framelinvel name="cg_vel" objtype="site" objname="cg"/>
    <framelinacc name="cg_acc" objtype="site" objname="cg"/>
    <frameangvel name="cg_angvel" objtype="site" objname="cg"/>
    <velocimeter name="speed_local" site="cg"/>
    <gyro name="gyro" site="cg"/>
    <accelerometer name="accelerometer" site="cg"/>
    <framelinvel name="hub_vel_fl" objtype="site" objname="hub_fl"/>
    <framelinvel name="hub_vel_fr" objtype="site" objname="hub_fr"/>
    <framelinvel name="hub_vel_rl" objtype="site" objname="hub_rl"/>
    <framelinvel name="hub_vel_rr" objtype="site" objname="hub_rr"/>
    <jointvel name="wheel_speed_fl" joint="spin_fl"/>
    <jointvel name="wheel_speed_fr" joint="spin_fr"/>
    <jointvel name="wheel_speed_rl" joint="spin_rl"/>
    <jointvel name="wheel_speed_rr" joint="spin_rr"/>
    <jointpos name="steer_angle_fl" joint="steer_fl"/>
    <jointpos name="steer_angle_fr" joint="steer_fr"/>
    <!-- The wheels' normal loads (the compiled actuation reads them: tasks/actuation.py). -->
    <touch name="load_fl" site="touch_fl"/>
    <touch name="load_fr" site="touch_fr"/>
    <touch name="load_rl" site="touch_rl"/>
    <touch name="load_rr" site="touch_rr"/>
  </sensor>
</mujoco>
