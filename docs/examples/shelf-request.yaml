# From the lower compartment of the demo shelf to the upper one, at half speed (MoveIt's scaling
# factors: armfilter plan honours both; 0 or absent means 1).
start_state:
  joint_state:
    name: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6, panda_joint7]
    position: [-0.2232, 0.491, 0.4401, -1.9672, 0.016, 3.2377, 1.1204]
goal_constraints:
  - joint_constraints:
      - joint_name: panda_joint1
        position: 0.2263
      - joint_name: panda_joint2
        position: 1.1086
      - joint_name: panda_joint3
        position: -1.5607
      - joint_name: panda_joint4
        position: -0.6789
      - joint_name: panda_joint5
        position: 1.4734
      - joint_name: panda_joint6
        position: 2.378
      - joint_name: panda_joint7
        position: 2.2998
group_name: panda_arm
max_velocity_scaling_factor: 0.5
max_acceleration_scaling_factor: 0.5
