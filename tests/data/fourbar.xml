<mujoco model="fourbar">
  <!-- Planar four-bar linkage (crank A-B, coupler B-C, rocker D-C) in the XZ plane; the
       loop is closed by a connect at C.  Inertias come from the capsule geoms. -->
  <compiler angle="radian"/>
  <option gravity="0 0 -9.81"><flag contact="disable"/></option>
  <default><joint type="hinge" axis="0 1 0"/><geom type="capsule" size="0.02"/></default>
  <worldbody>
    <body name="crank" pos="0 0 0">
      <joint name="A"/>
      <geom fromto="0 0 0 0.20000000000000007 0 0.34641016151377546" mass="1.0"/>
      <body name="coupler" pos="0.20000000000000007 0 0.34641016151377546">
        <joint name="B"/>
        <geom fromto="0 0 0 0.66108145786645567 0 0.44143604089599098" mass="1.5"/>
      </body>
    </body>
    <body name="rocker" pos="1 0 0">
      <joint name="D"/>
      <geom fromto="0 0 0 -0.13891854213354426 0 0.78784620240976644" mass="2.0"/>
    </body>
  </worldbody>
  <equality>
    <connect name="C" body1="coupler" body2="rocker" anchor="0.66108145786645567 0 0.44143604089599098"/>
  </equality>
  <actuator>
    <motor name="M" joint="A" gear="1" ctrlrange="-5 5"/>
  </actuator>
</mujoco>
