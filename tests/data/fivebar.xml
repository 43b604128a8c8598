<mujoco model="fivebar">
  <!-- Planar five-bar linkage: two motorised cranks (A-B, E-D) and two distal links (B-C,
       D-C) closed by a connect at C, in the XZ plane. -->
  <compiler angle="radian"/>
  <option gravity="0 0 -9.81"><flag contact="disable"/></option>
  <default><joint type="hinge" axis="0 1 0"/><geom type="capsule" size="0.015"/></default>
  <worldbody>
    <body name="crank_left" pos="0 0 0">
      <joint name="A"/>
      <geom fromto="0 0 0 -0.13680805733026749 0 0.37587704831436342" mass="0.5"/>
      <body name="distal_left" pos="-0.13680805733026749 0 0.37587704831436342">
        <joint name="B"/>
        <geom fromto="0 0 0 0.38680805733026746 0 0.32412295168563654" mass="0.6"/>
      </body>
    </body>
    <body name="crank_right" pos="0.5 0 0">
      <joint name="E"/>
      <geom fromto="0 0 0 0.13680805733026757 0 0.37587704831436336" mass="0.5"/>
      <body name="distal_right" pos="0.13680805733026757 0 0.37587704831436336">
        <joint name="D"/>
        <geom fromto="0 0 0 -0.38680805733026757 0 0.3241229516856366" mass="0.6"/>
      </body>
    </body>
  </worldbody>
  <equality>
    <connect name="C" body1="distal_left" body2="distal_right" anchor="0.38680805733026746 0 0.32412295168563654"/>
  </equality>
  <actuator>
    <motor name="M_left" joint="A" ctrlrange="-3 3"/>
    <motor name="M_right" joint="E" ctrlrange="-3 3"/>
  </actuator>
</mujoco>
