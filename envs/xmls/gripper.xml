<!-- The Fetch gripper without the arm: a body on three world-aligned slide joints,
     pulled by a mocap point constraint, with the stock fingers, masses and grip site.
     Included inside <worldbody> by every task scene. See envs/README.md. -->
<mujoco>
  <body mocap="true" name="robot0:mocap" pos="1.34194754 0.74910039 0.55473344">
    <geom conaffinity="0" contype="0" rgba="0 0.5 0 0.7" size="0.005 0.005 0.005" type="box"/>
  </body>
  <body name="robot0:gripper_base" pos="1.34194754 0.74910039 0.55473344" gravcomp="0.5">
    <!-- Damping and gravity compensation stand in for the arm the weld drags along;
         fitted to FetchX-v4 gripper trajectories (benchmarks/fit_gripper.py). -->
    <joint name="robot0:grip_slide_x" type="slide" axis="1 0 0" damping="0"/>
    <joint name="robot0:grip_slide_y" type="slide" axis="0 1 0" damping="1.64"/>
    <joint name="robot0:grip_slide_z" type="slide" axis="0 0 1" damping="4.09"/>
    <body name="robot0:gripper_link" quat="1 0 1 0" gravcomp="0.5">
      <inertial diaginertia="0.0024 0.0019 0.0013" mass="1.5175" pos="-0.09 -0.0001 -0.0017" quat="0 0.7071 0 0.7071"/>
      <site name="robot0:grip" pos="0.02 0 0" rgba="0 0 0 0" size="0.02 0.02 0.02"/>
      <geom name="robot0:gripper_palm" type="box" pos="-0.094 0 0.0017" size="0.04 0.0617 0.063"
            contype="0" conaffinity="0" rgba="0.356 0.361 0.376 1" mass="0"/>
      <body name="robot0:r_gripper_finger_link" pos="0 0.0159 0" gravcomp="0.5">
        <inertial diaginertia="0.1 0.1 0.1" mass="4" pos="-0.01 0 0"/>
        <joint name="robot0:r_gripper_finger_joint" type="slide" axis="0 1 0" range="0 0.05" limited="true"
               armature="100" damping="1000" solimplimit="0.99 0.999 0.01" solreflimit="0.01 1"/>
        <geom name="robot0:r_gripper_finger_link" type="box" pos="0 -0.008 0" size="0.0385 0.007 0.0135"
              contype="0" conaffinity="0" condim="4" friction="1 0.05 0.01" margin="0.001"
              solimp="0.99 0.99 0.01" solref="0.01 1" rgba="0.356 0.361 0.376 1" mass="0"/>
        <!-- Fingertip: the finger-table contact point (envs/README.md, "fingertips").
             The gripper only translates, so one point at the finger's bottom face gives
             the same force as the box's four corner contacts, at a quarter of the rows. -->
        <geom name="robot0:r_fingertip" type="sphere" pos="0.0375 -0.008 0" size="0.001" contype="0" conaffinity="0" mass="0" rgba="0 0 0 0"/>
      </body>
      <body name="robot0:l_gripper_finger_link" pos="0 -0.0159 0" gravcomp="0.5">
        <inertial diaginertia="0.1 0.1 0.1" mass="4" pos="-0.01 0 0"/>
        <joint name="robot0:l_gripper_finger_joint" type="slide" axis="0 -1 0" range="0 0.05" limited="true"
               armature="100" damping="1000" solimplimit="0.99 0.999 0.01" solreflimit="0.01 1"/>
        <geom name="robot0:l_gripper_finger_link" type="box" pos="0 0.008 0" size="0.0385 0.007 0.0135"
              contype="0" conaffinity="0" condim="4" friction="1 0.05 0.01" margin="0.001"
              solimp="0.99 0.99 0.01" solref="0.01 1" rgba="0.356 0.361 0.376 1" mass="0"/>
        <geom name="robot0:l_fingertip" type="sphere" pos="0.0375 0.008 0" size="0.001" contype="0" conaffinity="0" mass="0" rgba="0 0 0 0"/>
      </body>
    </body>
  </body>
</mujoco>
