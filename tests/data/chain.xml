<mujoco model="chain">
  <!-- An open chain exercising the MJCF import: a body welded to the world, hinge, slide,
       ball, a Cardan pair of hinges, a welded child (merged), a free body; inertias given as
       fullinertia, as diaginertia with a rotated principal frame, and from geoms; motors with
       negative gear, ctrlrange and forcerange. -->
  <compiler angle="degree"/>
  <option gravity="0.3 -0.2 -9.81"><flag contact="disable"/></option>
  <worldbody>
    <body name="base" pos="0 0 0.1">
      <geom type="box" size="0.1 0.1 0.05" mass="5"/>
      <body name="link1" pos="0 0 0.1" euler="10 20 30">
        <joint name="h1" type="hinge" axis="0.2 0.1 1" pos="0.01 0 0"/>
        <inertial pos="0.1 0.02 0.01" mass="2" fullinertia="0.05 0.04 0.03 0.001 -0.002 0.003"/>
        <body name="link2" pos="0.3 0 0" euler="0 -30 15">
          <joint name="s2" type="slide" axis="1 0.2 0" pos="0 0.05 0"/>
          <inertial pos="0.05 0 0.02" euler="30 10 -20" mass="1.2" diaginertia="0.02 0.015 0.01"/>
          <body name="tip" pos="0.2 0.05 0">
            <geom type="sphere" size="0.04" mass="0.3"/>
          </body>
          <body name="link3" pos="0.25 0 0">
            <joint name="b3" type="ball" pos="0 0 0.02"/>
            <geom type="capsule" fromto="0 0 0 0 0.1 0.25" size="0.03" mass="0.8"/>
            <body name="link4" pos="0 0.1 0.25" euler="5 0 0">
              <joint name="u4_1" type="hinge" axis="1 0 0"/>
              <joint name="u4_2" type="hinge" axis="0 1 0"/>
              <geom type="box" size="0.03 0.04 0.1" pos="0 0 0.1" mass="0.4"/>
            </body>
          </body>
        </body>
      </body>
    </body>
    <body name="floater" pos="0.5 0.5 1" quat="0.8 0.2 0.4 0.4">
      <freejoint name="free"/>
      <inertial pos="0.02 -0.01 0.03" mass="1.5" fullinertia="0.02 0.03 0.025 0.001 0.002 -0.001"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="m1" joint="h1" gear="-2" ctrlrange="-1 1"/>
    <motor name="m2" joint="s2" gear="3" ctrlrange="-2 2" forcerange="-4 4"/>
  </actuator>
</mujoco>
