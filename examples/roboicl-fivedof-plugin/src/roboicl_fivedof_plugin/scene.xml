<!-- The fivedof scene (roboicl_fivedof_plugin/arm.py): a table, a 5-joint arm (waist, shoulder,
     elbow, wrist pitch, wrist roll) with a parallel gripper, two cameras ("front" across the table,
     "wrist" on the hand) and a free blue block. The controlled point is the site "grip" between
     the fingertips, not a body; its offset in the hand's frame is the IK chain's tip_offset.
     Sizes match arm.py and tasks.py: finger travel 0.035 m FINGER_TRAVEL_M, block half size
     0.02 m BLOCK_HALF_M. -->
<mujoco model="fivedof">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <quality offsamples="0"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5"/>
  </visual>
  <default>
    <joint damping="2" armature="0.05"/>
    <!-- Links are visual only: fewer contact pairs keep the 2 ms physics step cheap. -->
    <geom contype="0" conaffinity="0" density="400" rgba="0.9 0.55 0.2 1"/>
    <default class="solid">
      <geom contype="1" conaffinity="1" condim="4" friction="1.2 0.02 0.002" solref="0.004 1"/>
    </default>
    <default class="finger">
      <geom contype="1" conaffinity="1" condim="4" friction="2.0 0.05 0.002" solref="0.004 1"
            rgba="0.15 0.15 0.18 1" density="800"/>
    </default>
  </default>
  <worldbody>
    <light pos="0.3 0 1.4" dir="0 0 -1" diffuse="0.6 0.6 0.6"/>
    <geom name="table" class="solid" type="box" pos="0.25 0 -0.025" size="0.4 0.45 0.025"
          rgba="0.82 0.82 0.78 1"/>
    <camera name="front" pos="0.72 0 0.5" xyaxes="0 1 0 -0.707 0 0.707" fovy="55"/>
    <body name="block" pos="0.32 0 0.02">
      <freejoint name="block"/>
      <geom name="block" class="solid" type="box" size="0.02 0.02 0.02" mass="0.05"
            rgba="0.15 0.3 0.9 1"/>
    </body>
    <body name="base" pos="0 0 0">
      <geom type="cylinder" pos="0 0 0.05" size="0.06 0.05" rgba="0.3 0.3 0.33 1"/>
      <body name="turret" pos="0 0 0.1" gravcomp="1">
        <joint name="waist" axis="0 0 1" range="-2.6 2.6"/>
        <geom type="cylinder" pos="0 0 0.04" size="0.045 0.04"/>
        <body name="upper_arm" pos="0 0 0.08" gravcomp="1">
          <joint name="shoulder" axis="0 1 0" range="-1.6 1.6"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.28" size="0.03"/>
          <body name="forearm" pos="0 0 0.28" gravcomp="1">
            <joint name="elbow" axis="0 1 0" range="-2.5 2.5"/>
            <geom type="capsule" fromto="0 0 0 0.24 0 0" size="0.025"/>
            <body name="wrist" pos="0.24 0 0" gravcomp="1">
              <joint name="wrist_pitch" axis="0 1 0" range="-2.2 2.2"/>
              <geom type="sphere" size="0.025"/>
              <body name="hand" pos="0.04 0 0" gravcomp="1">
                <joint name="wrist_roll" axis="1 0 0" range="-3.1 3.1"/>
                <geom type="box" pos="0.015 0 0" size="0.015 0.055 0.02" rgba="0.3 0.3 0.33 1"/>
                <camera name="wrist" pos="0.0 0 0.05" xyaxes="0 -1 0 0.45 0 0.89" fovy="70"/>
                <body name="finger_left" pos="0 0 0" gravcomp="1">
                  <joint name="finger_left" type="slide" axis="0 1 0" range="0 0.035"
                         damping="5" armature="0.01"/>
                  <geom name="finger_left" class="finger" type="box" pos="0.065 0.008 0"
                        size="0.028 0.006 0.012"/>
                </body>
                <body name="finger_right" pos="0 0 0" gravcomp="1">
                  <joint name="finger_right" type="slide" axis="0 -1 0" range="0 0.035"
                         damping="5" armature="0.01"/>
                  <geom name="finger_right" class="finger" type="box" pos="0.065 -0.008 0"
                        size="0.028 0.006 0.012"/>
                </body>
                <site name="grip" pos="0.08 0 0" size="0.005" rgba="1 0 0 0"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="waist" joint="waist" kp="900" kv="40"/>
    <position name="shoulder" joint="shoulder" kp="1200" kv="50"/>
    <position name="elbow" joint="elbow" kp="900" kv="35"/>
    <position name="wrist_pitch" joint="wrist_pitch" kp="300" kv="10"/>
    <position name="wrist_roll" joint="wrist_roll" kp="200" kv="6"/>
    <position name="finger_left" joint="finger_left" kp="150" kv="6" forcerange="-4 4"/>
    <position name="finger_right" joint="finger_right" kp="150" kv="6" forcerange="-4 4"/>
  </actuator>
</mujoco>
