<mujoco model="fetch_push_mjx">
  <compiler angle="radian" coordinate="local"/>
  <option timestep="0.005" iterations="8" ls_iterations="2" solver="Newton" cone="pyramidal" jacobian="dense" integrator="Euler">
    <flag warmstart="enable"/>
  </option>
  <worldbody>
    <geom name="floor0" pos="0.8 0.75 0" size="0.85 0.7 1" type="plane" contype="0" conaffinity="0" rgba="0.2 0.2 0.2 1"/>
    <body name="floor0" pos="0.8 0.75 0">
      <site name="target0" pos="0 0 0.5" size="0.02 0.02 0.02" rgba="1 0 0 1" type="sphere"/>
    </body>
    <include file="gripper.xml"/>
    <body pos="1.3 0.75 0.2" name="table0">
      <!-- The block's support: a plane at the top face (envs/README.md, "table top"). -->
      <geom name="table0_top" pos="0 0 0.2" size="0.25 0.35 0.01" type="plane" contype="0" conaffinity="0" rgba="0 0 0 0"/>
      <geom name="table0" size="0.25 0.35 0.2" type="box" mass="2000" contype="0" conaffinity="0" rgba="0.93 0.93 0.93 1"/>
    </body>
    <body name="object0" pos="1.25 0.53 0.4248922">
      <joint name="object0:joint" type="free" damping="0.01"/>
      <geom size="0.025 0.025 0.025" type="box" condim="3" name="object0" mass="2" contype="0" conaffinity="0" rgba="0.2 0.2 0.2 1"/>
      <site name="object0" pos="0 0 0" size="0.02 0.02 0.02" rgba="1 0 0 1" type="sphere"/>
    </body>
  </worldbody>
  <equality>
    <!-- Stock: weld, solref="0.02 1". The gripper cannot rotate here, so a point
         constraint is the same pull with half the rows. Negative solref gives stiffness
         and damping directly (MuJoCo clamps a time constant to >= 2 sim_dt); the values
         are fitted so that one 25 Hz step moves the gripper as far as FetchX-v4 does. -->
    <connect name="mocap_weld" body1="robot0:mocap" body2="robot0:gripper_link" anchor="0 0 0" solimp="0.9 0.95 0.001" solref="-2114 -91.4"/>
  </equality>
  <contact>
    <pair geom1="robot0:r_fingertip" geom2="table0" condim="4" friction="1 1 0.05 0.01 0.01" margin="0.001" solref="-4723.6 -137.46" solimp="0.9857 0.9923 0.0055 0.5 2"/>
    <pair geom1="robot0:l_fingertip" geom2="table0" condim="4" friction="1 1 0.05 0.01 0.01" margin="0.001" solref="-4723.6 -137.46" solimp="0.9857 0.9923 0.0055 0.5 2"/>
    <pair geom1="object0" geom2="table0_top" condim="3" friction="1 1 0.005 0.0001 0.0001" solref="0.02 1" solimp="0.9 0.95 0.001 0.5 2"/>
    <pair geom1="object0" geom2="floor0" condim="3" friction="1 1 0.005 0.0001 0.0001" solref="0.02 1" solimp="0.9 0.95 0.001 0.5 2"/>
    <!-- Finger-block: the stock mixed parameters except solimp's dmin/dmax, 0.85 0.9
         instead of 0.945 0.97, fitted to FetchPush-v4's block one step ahead
         (benchmarks/fit_contact.py; envs/README.md, item 4). -->
    <pair geom1="robot0:r_gripper_finger_link" geom2="object0" condim="4" friction="1 1 0.05 0.01 0.01" margin="0.001" solref="0.015 1" solimp="0.85 0.9 0.0055 0.5 2"/>
    <pair geom1="robot0:l_gripper_finger_link" geom2="object0" condim="4" friction="1 1 0.05 0.01 0.01" margin="0.001" solref="0.015 1" solimp="0.85 0.9 0.0055 0.5 2"/>
  </contact>
</mujoco>
