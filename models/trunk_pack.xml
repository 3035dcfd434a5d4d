<!--
  packmj trunk-pack model (Ren, Jones & Howard, J. Appl. Math. 2013, sections 2.1-2.4).

  Frames as the paper: global x forward, y up, z right, gravity -y (m/s^2). The trunk body's origin is the trunk
  CoM; the pack body's origin is the pack CoM. Units SI throughout (m, kg, kg m^2, s).

  The values here are NOMINAL. packmj.model.build_model() writes the pack file's values into the model with MjSpec:
  pack mass, inertia about the pack CoM, unloaded CoM offset d (pack body pos), c1 (slide armature) and gravity.
  The suspension (eq. 7) is not expressible by MuJoCo's joint stiffness/damping (sign(q) q^2 terms, implicit
  c2, c3 in u_ddot) and is applied by the drive callback (packmj/_native/drive.c).

  The trunk is on a free joint and is driven kinematically by computed torque in that callback (a mocap body
  would pass no acceleration to the pack). Names below are used by the code: keep them.
-->
<mujoco model="trunk_pack">
  <compiler angle="radian" autolimits="true"/>

  <!-- RK4: the drive tabulates the prescribed trunk acceleration on the RK4 half-step grid. -->
  <option timestep="0.001" integrator="RK4" gravity="0 -9.81 0">
    <flag contact="disable"/>
  </option>

  <default>
    <!-- Slide of the pack along the trunk y axis. armature = c1, kg (inertial coupling, eq. 7); nominal 0.8 kg. -->
    <default class="pack_slide">
      <joint type="slide" axis="0 1 0" armature="0.8" damping="0" stiffness="0" limited="false"/>
    </default>
    <default class="visual">
      <geom type="box" contype="0" conaffinity="0" group="1" density="0"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 3 2" dir="0 -1 -0.5"/>
    <!-- Trunk: 32.6 kg and radii of gyration of the whole trunk of a 75 kg male (de Leva 1996). Irrelevant to
         the pack response (the trunk motion is prescribed); they only set the drive wrench. -->
    <body name="trunk" pos="0 1.25 0">
      <freejoint name="trunk_free"/>
      <inertial pos="0 0 0" mass="32.6" diaginertia="0.856 0.26 0.99"/>
      <geom name="trunk_box" class="visual" size="0.11 0.26 0.17" rgba="0.8 0.6 0.5 0.6"/>
      <site name="trunk_com" size="0.01"/>
      <!-- Pack: nominal 11.5 kg box 0.20 x 0.50 x 0.35 m, CoM d = (-0.22, 0.05, 0) m from the trunk CoM. -->
      <body name="pack" pos="-0.22 0.05 0">
        <joint name="pack_slide" class="pack_slide"/>
        <inertial pos="0 0 0" mass="11.5" fullinertia="0.3570 0.1557 0.2779 0 0 0"/>
        <geom name="pack_box" class="visual" size="0.10 0.25 0.175" rgba="0.2 0.4 0.8 0.7"/>
        <site name="pack_com" size="0.01"/>
      </body>
    </body>
  </worldbody>

  <sensor>
    <!-- Force and moment of the trunk (bearer) on the pack at its CoM, pack axes: F_p (eq. 9), M_p (eq. 4b). -->
    <force name="pack_force" site="pack_com"/>
    <torque name="pack_torque" site="pack_com"/>
    <jointpos name="pack_u" joint="pack_slide"/>
    <jointvel name="pack_u_dot" joint="pack_slide"/>
  </sensor>
</mujoco>
