"""The robot side: URDF models, batched forward kinematics, voxelized robot R(q), swept free space,
contact from joint torques and collision hypothesis sets."""
