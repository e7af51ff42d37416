<!-- The toy arm of tests/support/toy_arm.py: six joints, a two-finger gripper, one camera. -->
<mujoco model="toy_arm">
  <!-- Link lengths: shoulder at z=0.2, 0.3 m upper arm, 0.25 m forearm, 0.08 m to the tool frame.
       Finger travel 0.04 m is toy_arm.FINGER_OPEN_M. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <!-- the offscreen buffer is sized to the camera image (IMAGE_W x IMAGE_H) in toy_arm.py -->
  <visual><quality offsamples="0"/></visual>
  <default>
    <joint damping="0.5" armature="0.02"/>
    <!-- no contacts: the toy only needs kinematics, dynamics and tracking -->
    <geom density="300" rgba="0.7 0.7 0.75 1" contype="0" conaffinity="0"/>
    <position kp="300" kv="5"/>
  </default>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="1 1 0.01" rgba="0.3 0.3 0.3 1"/>
    <camera name="front" pos="1.3 0 0.5" xyaxes="0 1 0 -0.2 0 1" fovy="60"/>
    <site name="target" pos="0.35 0 0.35" size="0.015" rgba="1 0 0 1"/>
    <body name="base" pos="0 0 0.05">
      <geom type="cylinder" size="0.06 0.05"/>
      <body name="link1" pos="0 0 0.05">
        <joint name="j1" axis="0 0 1" range="-3 3"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.035"/>
        <body name="link2" pos="0 0 0.1">
          <joint name="j2" axis="0 1 0" range="-2 2"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03"/>
          <body name="link3" pos="0 0 0.3">
            <joint name="j3" axis="0 1 0" range="-2.5 2.5"/>
            <geom type="capsule" fromto="0 0 0 0.15 0 0" size="0.025"/>
            <body name="link4" pos="0.15 0 0">
              <joint name="j4" axis="1 0 0" range="-3 3"/>
              <geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.022"/>
              <body name="link5" pos="0.12 0 0">
                <joint name="j5" axis="0 1 0" range="-2 2" pos="-0.02 0 0"/>
                <geom type="sphere" size="0.025" pos="-0.02 0 0"/>
                <body name="link6" pos="0.06 0 0" quat="0.9238795 0 0.3826834 0">
                  <joint name="j6" axis="1 0 0" range="-3 3" pos="-0.08 0 0"/>
                  <geom type="box" size="0.01 0.04 0.01" pos="-0.04 0 0"/>
                  <body name="finger_l" pos="0 0.0 0">
                    <joint name="finger_l" type="slide" axis="0 1 0" range="0 0.04"/>
                    <geom type="box" size="0.02 0.005 0.01" pos="0.01 0.005 0" rgba="0.2 0.6 0.9 1"/>
                  </body>
                  <body name="finger_r" pos="0 0.0 0">
                    <joint name="finger_r" type="slide" axis="0 -1 0" range="0 0.04"/>
                    <geom type="box" size="0.02 0.005 0.01" pos="0.01 -0.005 0" rgba="0.2 0.6 0.9 1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="a1" joint="j1" kp="1500" kv="18"/>
    <position name="a2" joint="j2" kp="2000" kv="25"/>
    <position name="a3" joint="j3" kp="1000" kv="11"/>
    <position name="a4" joint="j4"/>
    <position name="a5" joint="j5"/>
    <position name="a6" joint="j6"/>
    <position name="af_l" joint="finger_l" kp="100" kv="2"/>
    <position name="af_r" joint="finger_r" kp="100" kv="2"/>
  </actuator>
</mujoco>
