<mujoco model="pursuit_n3_m3">
  <compiler angle="radian"/>

  <option timestep="0.02" gravity="0 0 0" iterations="3" ls_iterations="3">
    <flag gravity="disable" eulerdamp="disable"/>
  </option>

  <visual>
    <global offwidth="1280" offheight="1280"/>
  </visual>

  <worldbody>
    <geom name="arena" size="1 1 0.05" type="plane" contype="0" conaffinity="0" rgba="0.93 0.93 0.9 1"/>
    <geom name="wall_north" size="1 1 0.05" pos="0 1 0.08" quat="0.707107 0.707107 0 0" type="plane" contype="2" conaffinity="0" condim="1" margin="0.005" rgba="0 0 0 0"/>
    <geom name="wall_north_visual" size="1.04 0.02 0.08" pos="0 1.02 0.08" type="box" contype="0" conaffinity="0" rgba="0.55 0.55 0.6 1"/>
    <geom name="wall_south" size="1 1 0.05" pos="0 -1 0.08" quat="0.707107 -0.707107 0 0" type="plane" contype="2" conaffinity="0" condim="1" margin="0.005" rgba="0 0 0 0"/>
    <geom name="wall_south_visual" size="1.04 0.02 0.08" pos="0 -1.02 0.08" type="box" contype="0" conaffinity="0" rgba="0.55 0.55 0.6 1"/>
    <geom name="wall_east" size="1 1 0.05" pos="1 0 0.08" quat="0.707107 0 -0.707107 0" type="plane" contype="2" conaffinity="0" condim="1" margin="0.005" rgba="0 0 0 0"/>
    <geom name="wall_east_visual" size="0.02 1 0.08" pos="1.02 0 0.08" type="box" contype="0" conaffinity="0" rgba="0.55 0.55 0.6 1"/>
    <geom name="wall_west" size="1 1 0.05" pos="-1 0 0.08" quat="0.707107 0 0.707107 0" type="plane" contype="2" conaffinity="0" condim="1" margin="0.005" rgba="0 0 0 0"/>
    <geom name="wall_west_visual" size="0.02 1 0.08" pos="-1.02 0 0.08" type="box" contype="0" conaffinity="0" rgba="0.55 0.55 0.6 1"/>
    <camera name="top" pos="0 0 2.9"/>
    <light name="sun" pos="0 0 4" diffuse="0.8 0.8 0.8"/>
    <body name="obstacle0" pos="-0.5 -0.25 0.1" mocap="true">
      <geom name="obstacle0" size="0.1 0.1" type="cylinder" contype="2" conaffinity="0" condim="1" margin="0.005" rgba="0.25 0.25 0.25 1"/>
    </body>
    <body name="obstacle1" pos="0 -0.25 0.1" mocap="true">
      <geom name="obstacle1" size="0.1 0.1" type="cylinder" contype="2" conaffinity="0" condim="1" margin="0.005" rgba="0.25 0.25 0.25 1"/>
    </body>
    <body name="obstacle2" pos="0.5 -0.25 0.1" mocap="true">
      <geom name="obstacle2" size="0.1 0.1" type="cylinder" contype="2" conaffinity="0" condim="1" margin="0.005" rgba="0.25 0.25 0.25 1"/>
    </body>
    <body name="pursuer0" pos="0 0 0.05">
      <joint name="pursuer0_x" type="slide" axis="1 0 0"/>
      <joint name="pursuer0_y" type="slide" axis="0 1 0"/>
      <geom name="pursuer0" size="0.06" conaffinity="3" condim="1" margin="0.005" rgba="0.12 0.47 0.71 1" mass="1"/>
    </body>
    <body name="pursuer1" pos="0 0 0.05">
      <joint name="pursuer1_x" type="slide" axis="1 0 0"/>
      <joint name="pursuer1_y" type="slide" axis="0 1 0"/>
      <geom name="pursuer1" size="0.06" conaffinity="3" condim="1" margin="0.005" rgba="0.17 0.63 0.17 1" mass="1"/>
    </body>
    <body name="pursuer2" pos="0 0 0.05">
      <joint name="pursuer2_x" type="slide" axis="1 0 0"/>
      <joint name="pursuer2_y" type="slide" axis="0 1 0"/>
      <geom name="pursuer2" size="0.06" conaffinity="3" condim="1" margin="0.005" rgba="0.55 0.34 0.29 1" mass="1"/>
    </body>
    <body name="evader" pos="0 0 0.05">
      <joint name="evader_x" type="slide" axis="1 0 0"/>
      <joint name="evader_y" type="slide" axis="0 1 0"/>
      <geom name="evader" size="0.04" conaffinity="3" condim="1" margin="0.005" rgba="0.84 0.15 0.16 1" mass="1"/>
    </body>
  </worldbody>

  <actuator>
    <general name="pursuer0_ax" joint="pursuer0_x"/>
    <general name="pursuer0_ay" joint="pursuer0_y"/>
    <general name="pursuer1_ax" joint="pursuer1_x"/>
    <general name="pursuer1_ay" joint="pursuer1_y"/>
    <general name="pursuer2_ax" joint="pursuer2_x"/>
    <general name="pursuer2_ay" joint="pursuer2_y"/>
    <general name="evader_ax" joint="evader_x"/>
    <general name="evader_ay" joint="evader_y"/>
  </actuator>
</mujoco>
