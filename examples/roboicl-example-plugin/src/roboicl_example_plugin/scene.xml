<!-- The example_arm scene (roboicl_example_plugin/arm.py): a table, a 6-DoF arm with a parallel
     gripper, the "front" camera, a free red cube and a green pad (visual only). Names and sizes
     match arm.py and tasks.py: tcp is CONTROLLED_BODY, the finger travel 0.04 m FINGER_TRAVEL_M,
     the cube half size 0.02 m CUBE_HALF_M, the pad radius 0.05 m PAD_RADIUS_M. -->
<mujoco model="example_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <!-- The offscreen buffer (<global offwidth offheight>) is set in arm.py to fit the camera image. -->
  <visual>
    <quality offsamples="0"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5"/>
  </visual>
  <default>
    <joint damping="2" armature="0.05"/>
    <!-- Arm links are visual only: the guards keep the arm away from itself, and fewer contact
         pairs keep the 2 ms physics step cheap. -->
    <geom contype="0" conaffinity="0" density="400" rgba="0.75 0.75 0.78 1"/>
    <default class="solid">
      <geom contype="1" conaffinity="1" condim="4" friction="1.2 0.02 0.002" solref="0.004 1"/>
    </default>
    <default class="finger">
      <geom contype="1" conaffinity="1" condim="4" friction="2.0 0.05 0.002" solref="0.004 1"
            rgba="0.15 0.15 0.18 1" density="800"/>
    </default>
  </default>
  <asset>
    <texture name="wood" type="2d" builtin="checker" rgb1="0.62 0.52 0.40" rgb2="0.58 0.48 0.37"
             width="256" height="256"/>
    <material name="table" texture="wood" texrepeat="6 6"/>
  </asset>
  <worldbody>
    <light pos="0.4 0 1.4" dir="0 0 -1" diffuse="0.6 0.6 0.6"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="2 2 0.01" rgba="0.25 0.25 0.27 1"/>
    <geom name="table" class="solid" type="box" pos="0.3 0 -0.025" size="0.45 0.55 0.025"
          material="table"/>
    <camera name="front" pos="1.15 0 0.85" xyaxes="0 1 0 -0.6515 0 0.7586" fovy="50"/>
    <body name="pad" pos="0.4 0.1 0.0005">
      <geom name="pad" type="cylinder" size="0.05 0.0005" rgba="0.2 0.7 0.3 1"/>
    </body>
    <body name="cube" pos="0.4 -0.1 0.02">
      <freejoint name="cube"/>
      <geom name="cube" class="solid" type="box" size="0.02 0.02 0.02"
            mass="0.05" rgba="0.85 0.12 0.1 1"/>
    </body>
    <body name="base" pos="0 0 0">
      <geom type="cylinder" pos="0 0 0.05" size="0.07 0.05" rgba="0.3 0.3 0.33 1"/>
      <body name="link1" pos="0 0 0.1" gravcomp="1">
        <joint name="shoulder_pan" axis="0 0 1" range="-2.9 2.9"/>
        <geom type="cylinder" pos="0 0 0.04" size="0.05 0.04"/>
        <body name="link2" pos="0 0 0.08" gravcomp="1">
          <joint name="shoulder_lift" axis="0 1 0" range="-1.8 1.8"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.035"/>
          <body name="link3" pos="0 0 0.3" gravcomp="1">
            <joint name="elbow" axis="0 1 0" range="-2.4 2.4"/>
            <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.03"/>
            <body name="link4" pos="0.25 0 0" gravcomp="1">
              <joint name="forearm_roll" axis="1 0 0" range="-2.9 2.9"/>
              <geom type="cylinder" fromto="0 0 0 0.04 0 0" size="0.03"/>
              <body name="link5" pos="0.05 0 0" gravcomp="1">
                <joint name="wrist_pitch" axis="0 1 0" range="-2.2 2.2"/>
                <geom type="sphere" size="0.03"/>
                <body name="hand" pos="0.05 0 0" gravcomp="1">
                  <joint name="wrist_roll" axis="1 0 0" range="-3.1 3.1"/>
                  <geom type="box" pos="0.02 0 0" size="0.02 0.06 0.02" rgba="0.3 0.3 0.33 1"/>
                  <body name="finger_left" pos="0 0 0" gravcomp="1">
                    <joint name="finger_left" type="slide" axis="0 1 0" range="0 0.04"
                           damping="5" armature="0.01"/>
                    <geom name="finger_left" class="finger" type="box" pos="0.075 0.008 0"
                          size="0.028 0.006 0.012"/>
                  </body>
                  <body name="finger_right" pos="0 0 0" gravcomp="1">
                    <joint name="finger_right" type="slide" axis="0 -1 0" range="0 0.04"
                           damping="5" armature="0.01"/>
                    <geom name="finger_right" class="finger" type="box" pos="0.075 -0.008 0"
                          size="0.028 0.006 0.012"/>
                  </body>
                  <body name="tcp" pos="0.09 0 0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="shoulder_pan" joint="shoulder_pan" kp="900" kv="40"/>
    <position name="shoulder_lift" joint="shoulder_lift" kp="1200" kv="50"/>
    <position name="elbow" joint="elbow" kp="900" kv="35"/>
    <position name="forearm_roll" joint="forearm_roll" kp="300" kv="10"/>
    <position name="wrist_pitch" joint="wrist_pitch" kp="300" kv="10"/>
    <position name="wrist_roll" joint="wrist_roll" kp="200" kv="6"/>
    <position name="finger_left" joint="finger_left" kp="150" kv="6" forcerange="-4 4"/>
    <position name="finger_right" joint="finger_right" kp="150" kv="6" forcerange="-4 4"/>
  </actuator>
</mujoco>
