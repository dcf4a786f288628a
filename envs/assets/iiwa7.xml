<!--
  KUKA LBR iiwa 7 R800, written for this project (primitive geoms, no meshes).

  Source of the kinematic and inertial data: the public description of the
  LBR iiwa 7 by the Explicit robotics project (explicit-robotics.github.io,
  "Kuka LBR iiwa7": joint axes and points on them, centres of mass, masses and
  principal moments of inertia, all in the base frame {S} at the zero
  configuration, principal axes aligned with {S}). Flange 0.126 m above joint 6
  (KUKA's d7 of the iiwa 7 R800: 0.34 / 0.40 / 0.40 / 0.126 m).
  Link 1's published e1 = 0.2400 is read as 0.0240 (a misplaced digit; ten
  times the other moments of a 2.7 kg link). The published moments of links
  2, 3 and 4 violate the triangle inequality of a rigid body (A + B >= C);
  compiler balanceinertia replaces those by their mean (MuJoCo's rule).

  Joint position limits equal jaxsafe.JointLimits.iiwa7 (rad). They are stored
  as joint ranges but not enforced as constraints (limited="false"): the
  setpoints keep them in continuous time, and a limit constraint would act only
  on the servos' tracking overshoot (reported as the tracking error) while it
  makes every MJX step run the constraint solver. Body frames
  are parallel to {S} at the zero configuration; body positions are the joint
  heights. Joints 2 and 6 turn about +y, joint 4 about -y (as published).

  Control: position servos (kp, kv) with torque limits of the iiwa 7 R800
  (176, 176, 110, 110, 110, 40, 40 N m). The environment sets the servo target
  to q_ref + (kv / kp) v_ref (PD on the reference position and velocity) and
  compensates gravity and Coriolis forces through qfrc_applied. Armature
  (reflected rotor inertia) is an assumption of this model, not published data:
  it keeps the light wrist stable at a 1/240 s physics step.

  Collision geoms: capsules and cylinders of the class "arm" (contype 2,
  conaffinity 0: the arm collides with nothing, itself included, so no contact
  is ever computed for it; set conaffinity to 2 to enable self-collision).
  Other models (ball on plate) insert MJCF at the two "attachments" comments
  (inside the "flange" body, and at the end of the worldbody); bodies added
  there must not come before the arm's joints in qpos.
-->
<mujoco model="iiwa7">
  <compiler angle="radian" autolimits="true" balanceinertia="true"/>
  <option timestep="0.004166666666666667" integrator="implicitfast"/>

  <default>
    <default class="arm">
      <geom type="capsule" contype="2" conaffinity="0" rgba="0.9 0.5 0.1 1" density="0"/>
      <joint type="hinge" damping="0.5" armature="0.1" limited="false"/>
      <position ctrllimited="false" forcelimited="true"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="2 2 0.1" contype="0" conaffinity="0" rgba="0.8 0.8 0.8 1"/>
    <geom name="link0" class="arm" type="cylinder" size="0.1 0.07625" pos="0 0 0.07625"
          rgba="0.4 0.4 0.4 1"/>
    <body name="link1" pos="0 0 0.1525" childclass="arm">
      <joint name="joint1" axis="0 0 1" range="-2.96705972839 2.96705972839"/>
      <inertial pos="0 -0.0187 0.1016" mass="2.7426" diaginertia="0.0240 0.0240 0.0128"/>
      <geom name="link1_geom" size="0.07" fromto="0 0 0.02 0 0 0.1875"/>
      <body name="link2" pos="0 0 0.1875">
        <joint name="joint2" axis="0 1 0" range="-2.09439510239 2.09439510239"/>
        <inertial pos="-0.0002 0.014 0.0825" mass="4.9464" diaginertia="0.0468 0.0282 0.0101"/>
        <geom name="link2_geom" size="0.07" fromto="0 0 0 0 0 0.2125"/>
        <body name="link3" pos="0 0 0.2125">
          <joint name="joint3" axis="0 0 1" range="-2.96705972839 2.96705972839"/>
          <inertial pos="-0.0002 0.0195 0.0984" mass="2.5451" diaginertia="0.0200 0.0200 0.0600"/>
          <geom name="link3_geom" size="0.065" fromto="0 0 0 0 0 0.1875"/>
          <body name="link4" pos="0 0 0.1875">
            <joint name="joint4" axis="0 -1 0" range="-2.09439510239 2.09439510239"/>
            <inertial pos="-0.0002 -0.0091 0.086" mass="4.6376" diaginertia="0.0400 0.0270 0.0100"/>
            <geom name="link4_geom" size="0.065" fromto="0 0 0 0 0 0.212"/>
            <body name="link5" pos="0 0 0.212">
              <joint name="joint5" axis="0 0 1" range="-2.96705972839 2.96705972839"/>
              <inertial pos="0 -0.0135 0.0665" mass="1.7140" diaginertia="0.0190 0.0160 0.0120"/>
              <geom name="link5_geom" size="0.06" fromto="0 0 0 0 0 0.188"/>
              <body name="link6" pos="0 0 0.188">
                <joint name="joint6" axis="0 1 0" range="-2.09439510239 2.09439510239"/>
                <inertial pos="-0.0003 -0.0196 0.0171" mass="2.4272" diaginertia="0.0070 0.0060 0.0050"/>
                <geom name="link6_geom" size="0.06" fromto="0 0 -0.03 0 0 0.0796"/>
                <body name="link7" pos="0 0 0.0796">
                  <joint name="joint7" axis="0 0 1" range="-3.05432619099 3.05432619099"/>
                  <inertial pos="0 0.0001 0.011" mass="0.4219" diaginertia="0.0003 0.0003 0.0005"/>
                  <geom name="link7_geom" type="cylinder" size="0.045 0.0232" pos="0 0 0.0232"/>
                  <body name="flange" pos="0 0 0.0464">
                    <site name="flange" size="0.01"/>
                    <!-- flange attachments -->
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <!-- world attachments -->
  </worldbody>

  <actuator>
    <position class="arm" name="servo1" joint="joint1" kp="2000" kv="100" forcerange="-176 176"/>
    <position class="arm" name="servo2" joint="joint2" kp="2000" kv="100" forcerange="-176 176"/>
    <position class="arm" name="servo3" joint="joint3" kp="1500" kv="70" forcerange="-110 110"/>
    <position class="arm" name="servo4" joint="joint4" kp="1500" kv="70" forcerange="-110 110"/>
    <position class="arm" name="servo5" joint="joint5" kp="800" kv="40" forcerange="-110 110"/>
    <position class="arm" name="servo6" joint="joint6" kp="600" kv="30" forcerange="-40 40"/>
    <position class="arm" name="servo7" joint="joint7" kp="400" kv="20" forcerange="-40 40"/>
  </actuator>
</mujoco>
