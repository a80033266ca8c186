<!-- A two-link planar arm on a table reaching a green target, and the rig that films it: three
     cameras named as the real rig's topics would be (front, side, overhead). The floor plane's
     material is called "grid": the simulator makes those planes translucent over the background
     video, as the Distracting Control Suite does. Everything the colour walk should recolour has a
     material. -->
<mujoco model="two_link_rig">
  <compiler angle="radian"/>
  <option timestep="0.02"/>
  <visual>
    <headlight ambient=".35 .35 .35" diffuse=".6 .6 .6" specular=".1 .1 .1"/>
    <map znear=".01"/>
  </visual>
  <default>
    <joint type="hinge" axis="0 0 1" damping=".05"/>
    <geom contype="0" conaffinity="0"/>
    <motor gear=".2" ctrlrange="-1 1" ctrllimited="true"/>
  </default>
  <asset>
    <texture name="skybox" type="skybox" builtin="gradient" rgb1=".45 .55 .65" rgb2=".05 .05 .1" width="128"
             height="768"/>
    <texture name="grid" type="2d" builtin="checker" rgb1=".22 .26 .3" rgb2=".3 .34 .38" width="128" height="128"
             mark="edge" markrgb=".45 .45 .45"/>
    <material name="grid" texture="grid" texrepeat="6 6" texuniform="true"/>
    <material name="base" rgba=".25 .25 .28 1"/>
    <material name="link" rgba=".95 .6 .15 1"/>
    <material name="tip" rgba=".9 .15 .15 1"/>
    <material name="target" rgba=".2 .8 .3 1"/>
  </asset>
  <worldbody>
    <light name="top" pos="0 0 2.5" dir="0 0 -1" diffuse=".6 .6 .6"/>
    <geom name="table" type="plane" size=".6 .6 .05" material="grid"/>
    <!-- The rig: fixed cameras looking at the arm's base. -->
    <camera name="front" pos="0 -.7 .6" xyaxes="1 0 0 0 .65 .76" fovy="45"/>
    <camera name="side" pos=".7 0 .6" xyaxes="0 1 0 -.65 0 .76" fovy="45"/>
    <camera name="overhead" pos="0 -.2 .9" xyaxes="1 0 0 0 .98 .22" fovy="45"/>
    <geom name="target" type="cylinder" pos=".2 .2 .005" size=".05 .005" material="target"/>
    <body name="arm" pos="0 0 .04">
      <geom name="base" type="cylinder" pos="0 0 -.02" size=".045 .02" material="base"/>
      <joint name="shoulder"/>
      <geom name="upper_arm" type="capsule" fromto="0 0 0 .2 0 0" size=".02" material="link"/>
      <body name="forearm" pos=".2 0 0">
        <joint name="elbow" range="-2.6 2.6" limited="true"/>
        <geom name="forearm" type="capsule" fromto="0 0 0 .17 0 0" size=".016" material="link"/>
        <body name="hand" pos=".17 0 0">
          <geom name="fingertip" type="sphere" size=".025" material="tip"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder" joint="shoulder"/>
    <motor name="elbow" joint="elbow"/>
  </actuator>
</mujoco>
