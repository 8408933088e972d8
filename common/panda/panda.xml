<!--
  Franka Emika Panda, written for Kobo from Franka's published kinematics and limits
  (Franka Control Interface docs: modified Denavit-Hartenberg parameters, joint limits).

  Kinematics (Craig / modified DH, one row per joint i: a_{i-1} [m], d_i [m], alpha_{i-1} [rad]):
      joint1  a=0       d=0.333  alpha=0
      joint2  a=0       d=0      alpha=-pi/2
      joint3  a=0       d=0.316  alpha=pi/2
      joint4  a=0.0825  d=0      alpha=pi/2
      joint5  a=-0.0825 d=0.384  alpha=-pi/2
      joint6  a=0       d=0      alpha=pi/2
      joint7  a=0.088   d=0      alpha=pi/2
      flange  a=0       d=0.107  alpha=0
  Frame i relative to frame i-1 is Rot_x(alpha) Trans_x(a) Rot_z(theta_i) Trans_z(d), so each
  body sits at pos = (a, -d sin(alpha), d cos(alpha)) with quat = (cos(alpha/2), sin(alpha/2), 0, 0)
  and its hinge turns about the local z axis. The hand is mounted on the flange rotated by
  -pi/4 about z; its TCP lies 0.1034 m further along z (Franka Hand).

  Geometry is capsules (collision and visual at once); masses follow the published
  identification (Gaz et al., RA-L 2019) roughly and inertias are derived from the capsules.
  Every moving body has gravcomp="1": the controller sees a gravity-free arm, like the real
  robot's internal gravity compensation. Adjacent links never collide (MuJoCo filters
  parent-child pairs; the wrist pairs that overlap by construction are excluded explicitly).
  Actuators are torque motors with Franka's torque limits; the PD law runs in Python.
-->
<mujoco model="kobo_panda">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>

  <default>
    <!-- stiff joint limits (time constant 4 ms at the 1 ms step): a contact pressing a joint
         against its limit must not push it through (0.65 mrad with MuJoCo's default 20 ms) -->
    <joint axis="0 0 1" armature="0.1" damping="0.5" solreflimit="0.004 1" solimplimit="0.95 0.99 0.0005"/>
    <geom type="capsule" contype="1" conaffinity="1" rgba="0.92 0.92 0.95 1" condim="3"/>
    <site size="0.01" rgba="1 0.2 0.2 1"/>
  </default>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <!-- table: top surface at z = 0, the robot base stands on it -->
    <geom name="table" type="box" pos="0.45 0 -0.025" size="0.75 0.8 0.025" rgba="0.55 0.4 0.3 1"/>

    <body name="link0" pos="0 0 0">
      <geom name="link0_geom" fromto="-0.05 0 0.06 0.0 0 0.06" size="0.07" mass="3.0"/>
      <geom name="link0_column" fromto="0 0 0.05 0 0 0.13" size="0.065" mass="0.6"/>

      <body name="link1" pos="0 0 0.333" gravcomp="1">
        <joint name="joint1" range="-2.8973 2.8973"/>
        <geom name="link1_geom" fromto="0 0 -0.19 0 0 -0.06" size="0.06" mass="4.97"/>

        <body name="link2" pos="0 0 0" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom name="link2_axis" fromto="0 0 -0.05 0 0 0.05" size="0.06" mass="0.3"/>
          <geom name="link2_geom" fromto="0 -0.06 0 0 -0.2 0" size="0.06" mass="0.35"/>

          <body name="link3" pos="0 -0.316 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
            <joint name="joint3" range="-2.8973 2.8973"/>
            <geom name="link3_geom" fromto="0 0 -0.12 0 0 -0.03" size="0.055" mass="2.0"/>
            <geom name="link3_elbow" fromto="0.02 0 -0.01 0.0825 0 -0.01" size="0.055" mass="1.23"/>

            <body name="link4" pos="0.0825 0 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom name="link4_axis" fromto="0 0 -0.04 0 0 0.04" size="0.055" mass="1.5"/>
              <geom name="link4_geom" fromto="-0.04 0.07 0 -0.0825 0.1 0" size="0.055" mass="2.09"/>

              <body name="link5" pos="-0.0825 0.384 0" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
                <joint name="joint5" range="-2.8973 2.8973"/>
                <geom name="link5_geom" fromto="0 0 -0.25 0 0 -0.1" size="0.05" mass="0.8"/>
                <geom name="link5_lower" fromto="0 0.08 -0.25 0 0.08 -0.15" size="0.035" mass="0.43"/>

                <body name="link6" pos="0 0 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                  <joint name="joint6" range="-0.0175 3.7525"/>
                  <geom name="link6_axis" fromto="0 0 -0.03 0 0 0.02" size="0.05" mass="0.9"/>
                  <geom name="link6_geom" fromto="0.03 0 0 0.088 0 0" size="0.045" mass="0.77"/>

                  <body name="link7" pos="0.088 0 0" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                    <joint name="joint7" range="-2.8973 2.8973"/>
                    <geom name="link7_geom" fromto="0 0 -0.02 0 0 0.07" size="0.045" mass="0.735"/>
                    <site name="flange" pos="0 0 0.107"/>

                    <body name="hand" pos="0 0 0.107" quat="0.92387953 0 0 -0.38268343" gravcomp="1">
                      <geom name="hand_geom" fromto="0 -0.09 0.06 0 0.09 0.06" size="0.03" mass="0.6"/>
                      <geom name="finger_left" fromto="0 0.02 0.07 0 0.02 0.1" size="0.01" mass="0.015"/>
                      <geom name="finger_right" fromto="0 -0.02 0.07 0 -0.02 0.1" size="0.01" mass="0.015"/>
                      <site name="tcp" pos="0 0 0.1034"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <!-- the wrist (links 5-7 and the hand) overlaps by construction: never self-collide there -->
    <!-- link0 is welded to the world, so MuJoCo's parent-child filter does not cover link0-link1 -->
    <exclude body1="link0" body2="link1"/>
    <exclude body1="link5" body2="link7"/>
    <exclude body1="link5" body2="hand"/>
    <exclude body1="link6" body2="hand"/>
    <exclude body1="link3" body2="link5"/>
    <exclude body1="link0" body2="link2"/>
  </contact>

  <actuator>
    <motor name="tau1" joint="joint1" ctrlrange="-87 87"/>
    <motor name="tau2" joint="joint2" ctrlrange="-87 87"/>
    <motor name="tau3" joint="joint3" ctrlrange="-87 87"/>
    <motor name="tau4" joint="joint4" ctrlrange="-87 87"/>
    <motor name="tau5" joint="joint5" ctrlrange="-12 12"/>
    <motor name="tau6" joint="joint6" ctrlrange="-12 12"/>
    <motor name="tau7" joint="joint7" ctrlrange="-12 12"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 -0.785398 0 -2.356194 0 1.570796 0.785398"/>
  </keyframe>
</mujoco>
